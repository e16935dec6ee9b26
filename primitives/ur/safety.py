"""UR safety status bits (RTDE ``safety_status_bits``), decoded into operator language.

AIMM never clears a protective or emergency stop by itself: the messages say what the operator
must do on the teach pendant.
"""

from __future__ import annotations

BITS = {
    0: "normal mode",
    1: "reduced mode",
    2: "protective stop",
    3: "recovery mode",
    4: "safeguard stop",
    5: "system emergency stop",
    6: "robot emergency stop",
    7: "emergency stop",
    8: "safety violation",
    9: "safety fault",
    10: "stopped due to safety",
}
PROTECTIVE = 1 << 2
SAFEGUARD = 1 << 4
EMERGENCY = (1 << 5) | (1 << 6) | (1 << 7)
FAULTS = (1 << 8) | (1 << 9)


def describe(bits: int) -> list[str]:
    return [name for bit, name in BITS.items() if bits & (1 << bit)]


def stop_message(bits: int) -> str | None:
    """Operator message for a safety stop, or None when the robot may move."""
    if bits & EMERGENCY:
        return ("emergency stop: release the e-stop button, then power on and release the brakes "
                "on the teach pendant once the cell is safe")
    if bits & PROTECTIVE:
        return ("protective stop: find what the robot hit or why it stopped, make the cell safe, "
                "then unlock the protective stop on the teach pendant (AIMM never unlocks it)")
    if bits & SAFEGUARD:
        return "safeguard stop: a safety input (door, light curtain) is open; close it to continue"
    if bits & FAULTS:
        return "safety fault or violation: see the teach pendant log and restart the safety system"
    if bits & (1 << 10):
        return "stopped due to safety: check the teach pendant"
    return None
