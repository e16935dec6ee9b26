"""The Robotiq 2F register map, pure (no I/O).

Robot -> gripper: 3 holding registers from 1000 (0x03E8), written with FC16:
  byte 0 ACTION REQUEST = rACT | rGTO << 3 | rATR << 4, byte 1-2 reserved,
  byte 3 rPR position request (0 open .. 255 closed), byte 4 rSP speed, byte 5 rFR force.
Gripper -> robot: 3 registers from 2000 (0x07D0), read with FC04 (FC03 works too):
  byte 0 GRIPPER STATUS = gACT | gGTO << 3 | gSTA << 4 | gOBJ << 6, byte 1 reserved,
  byte 2 FAULT (gFLT low nibble, kFLT high nibble), byte 3 gPR echo, byte 4 gPO position,
  byte 5 gCU current (x 10 mA).
Registers carry two bytes each, the lower-numbered byte in the high half.

Checked against frames published with Robotiq's manual (see tests/test_robotiq.py): activation
``09 10 03 E8 00 03 06 00 00 00 00 00 00 73 30``, close at full speed and force
``09 10 03 E8 00 03 06 09 00 00 FF FF FF 42 29``, status replies ``09 03 02 31 00 ..``
(activation complete) and ``09 03 06 B9 00 00 FF BD 00 ..`` (object detected while closing).
Fault classes per the manual: priority faults 0x05/0x07 (the action waits or is ignored), minor
faults 0x08/0x09 (red LED), major faults 0x0A-0x0F (a reset — a rising edge on rACT — is needed).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

COMMAND_REGISTER = 1000
STATUS_REGISTER = 2000
DEFAULT_SLAVE = 9


class ObjectStatus(IntEnum):
    MOVING = 0  # fingers moving toward the requested position, no object
    CONTACT_OPENING = 1  # stopped by an object while opening
    CONTACT_CLOSING = 2  # stopped by an object while closing
    AT_POSITION = 3  # reached the requested position: no object (or lost)


class ActivationStatus(IntEnum):
    RESET = 0
    IN_PROGRESS = 1
    UNUSED = 2
    COMPLETE = 3


FAULTS: dict[int, str] = {
    0x00: "no fault",
    0x05: "action delayed: activation (re-activation) must complete first",
    0x07: "the activation bit must be set before an action",
    0x08: "maximum operating temperature exceeded (85 C inside): let it cool below 80 C",
    0x09: "no communication for at least 1 second",
    0x0A: "under minimum operating voltage: check the 24 V supply",
    0x0B: "automatic release in progress",
    0x0C: "internal fault, contact Robotiq support",
    0x0D: "activation fault: check that nothing obstructs the fingers",
    0x0E: "overcurrent triggered: the fingers are jammed or overloaded",
    0x0F: "automatic release completed",
}
# kFLT, the optional Robotiq controller's own fault (high nibble of the fault byte).
CONTROLLER_FAULTS: dict[int, str] = {
    0x04: "controller: 24 V not detected",
    0x05: "controller: no gripper detected",
    0x09: "controller: communication not ready (booting?)",
    0x0C: "controller: emergency stop triggered",
    0x0E: "controller: overcurrent protection triggered",
}
# Priority faults: the action waits (0x05) or is ignored (0x07) — the caller's own checks say
# more. 0x09 means the gripper saw a gap of >= 1 s in the polling; a reply to our read proves the
# line works again, so it is reported in the status but does not fail a command.
NON_BLOCKING_FAULTS = {0x05, 0x07, 0x09}
MAJOR_FAULTS = set(range(0x0A, 0x10))


@dataclass(frozen=True)
class Command:
    activate: bool = True
    go: bool = False
    auto_release: bool = False
    position: int = 0
    speed: int = 255
    force: int = 150

    def registers(self) -> list[int]:
        for name in ("position", "speed", "force"):
            v = getattr(self, name)
            if not 0 <= v <= 255:
                raise ValueError(f"{name} must be 0..255, got {v}")
        action = int(self.activate) | int(self.go) << 3 | int(self.auto_release) << 4
        return [action << 8, self.position & 0xFF, (self.speed << 8) | self.force]

    @classmethod
    def from_registers(cls, regs: list[int]) -> "Command":
        action = (regs[0] >> 8) & 0xFF
        return cls(activate=bool(action & 1), go=bool(action & 8), auto_release=bool(action & 16),
                   position=regs[1] & 0xFF, speed=(regs[2] >> 8) & 0xFF, force=regs[2] & 0xFF)


@dataclass(frozen=True)
class Status:
    activated: bool  # gACT
    going: bool  # gGTO
    activation: ActivationStatus  # gSTA
    object: ObjectStatus  # gOBJ
    fault: int  # gFLT
    position_request: int  # gPR
    position: int  # gPO
    current: int  # gCU
    controller_fault: int = 0  # kFLT

    @classmethod
    def from_registers(cls, regs: list[int]) -> "Status":
        b0 = (regs[0] >> 8) & 0xFF
        return cls(activated=bool(b0 & 1), going=bool(b0 & 8),
                   activation=ActivationStatus((b0 >> 4) & 3), object=ObjectStatus((b0 >> 6) & 3),
                   fault=(regs[1] >> 8) & 0x0F, position_request=regs[1] & 0xFF,
                   position=(regs[2] >> 8) & 0xFF, current=regs[2] & 0xFF,
                   controller_fault=(regs[1] >> 12) & 0x0F)

    def registers(self) -> list[int]:
        b0 = (int(self.activated) | int(self.going) << 3 | int(self.activation) << 4
              | int(self.object) << 6)
        fault = (self.controller_fault & 0x0F) << 4 | (self.fault & 0x0F)
        return [b0 << 8, (fault << 8) | self.position_request,
                (self.position << 8) | self.current]

    @property
    def fault_message(self) -> str | None:
        parts = []
        if self.fault:
            text = f"gripper fault 0x{self.fault:02X}: {FAULTS.get(self.fault, 'unknown fault code')}"
            if self.fault in MAJOR_FAULTS:
                text += " (cleared only by re-activating the gripper once the cause is fixed)"
            parts.append(text)
        if self.controller_fault:
            parts.append(f"kFLT 0x{self.controller_fault:X}: "
                         f"{CONTROLLER_FAULTS.get(self.controller_fault, 'unknown controller fault')}")
        return "; ".join(parts) or None

    @property
    def blocking_fault(self) -> bool:
        """A fault that must fail the command (everything but the priority faults and 0x09)."""
        return bool(self.controller_fault) or (bool(self.fault)
                                               and self.fault not in NON_BLOCKING_FAULTS)


@dataclass(frozen=True)
class Model:
    """Mapping between SI units and register bytes for one gripper model."""

    name: str
    stroke: float  # m, fully open
    closed_position: int  # register value at which the fingers touch
    speed_range: tuple[float, float]  # m/s at 0 and 255
    force_range: tuple[float, float]  # N at 0 and 255

    def width_to_position(self, width: float) -> int:
        frac = 1.0 - min(max(width / self.stroke, 0.0), 1.0)
        return int(round(frac * self.closed_position))

    def position_to_width(self, position: int) -> float:
        frac = min(position, self.closed_position) / self.closed_position
        return (1.0 - frac) * self.stroke

    def speed_byte(self, speed: float) -> int:
        lo, hi = self.speed_range
        return int(round(255 * min(max((speed - lo) / (hi - lo), 0.0), 1.0)))

    def force_byte(self, force: float) -> int:
        lo, hi = self.force_range
        return int(round(255 * min(max((force - lo) / (hi - lo), 0.0), 1.0)))

    def speed_of(self, byte: int) -> float:
        lo, hi = self.speed_range
        return lo + (hi - lo) * byte / 255.0


MODELS = {
    "2f-85": Model("2F-85", 0.085, 227, (0.020, 0.150), (20.0, 235.0)),
    "2f-140": Model("2F-140", 0.140, 227, (0.030, 0.250), (10.0, 125.0)),
}


def crc16_modbus(data: bytes) -> bytes:
    """CRC-16/Modbus (poly 0xA001 reflected, init 0xFFFF), low byte first as on the wire."""
    crc = 0xFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return bytes([crc & 0xFF, crc >> 8])
