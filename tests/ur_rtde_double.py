"""A test double of ur_rtde's three classes, at the exact boundary URArm uses.

It records every call, moves a UR5e model (our kinematics) so poses are consistent, and scripts
faults: a protective stop after N motion commands, a silent connection loss, constructors that
throw (as ur_rtde does after a protective stop).
"""

from __future__ import annotations

import time

import numpy as np

from aimm.geometry import ur_kinematics as kin
from aimm.geometry.transforms import T_from_ur, T_to_ur, invert
from primitives.ur.arm import RTDEClasses


class FakeRobot:
    def __init__(self) -> None:
        self.q = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])
        self.tcp = np.eye(4)
        self.safety_bits = 1  # normal mode
        self.connected = True
        self.calls: list[tuple] = []
        self.protective_stop_after: int | None = None  # motion commands before a stop
        self.constructor_failures = 0
        self.tool_inputs = [False, False]
        self.watchdog_kicks = 0
        self.freedrive = None
        self.motion_duration = 0.0  # s an asynchronous motion takes
        self._progress = -1  # ur_rtde toggles -1/-2 between consecutive async operations
        self._busy_until = 0.0

    @property
    def motions(self) -> list[tuple]:
        return [c for c in self.calls if c[0] in ("moveJ", "moveL")]

    def tcp_pose(self) -> list[float]:
        return T_to_ur(kin.fk(self.q) @ self.tcp)

    def async_progress(self) -> int:
        return 0 if time.monotonic() < self._busy_until else self._progress

    def _finish_async(self) -> None:
        self._progress = -2 if self._progress == -1 else -1
        self._busy_until = time.monotonic() + self.motion_duration

    def stop_motion(self) -> None:
        self._busy_until = 0.0

    def _motion(self, name: str, target, speed, accel, asynchronous=False) -> bool:
        self.calls.append((name, list(target), speed, accel))
        if not self.connected or self.safety_bits & 0b11111100:
            return False
        if self.protective_stop_after is not None:
            if self.protective_stop_after <= 0:
                self.safety_bits = 1 << 2  # protective stop: the motion stops half-way
                if asynchronous:
                    self._finish_async()
                    return True  # accepted, then stopped by the safety system while moving
                return False
            self.protective_stop_after -= 1
        if asynchronous:
            self._finish_async()
        if name == "moveJ":
            self.q = np.asarray(target, float)
        else:
            self.q = kin.ik_nearest(T_from_ur(target) @ invert(self.tcp), self.q)
        return True


def make_classes(robot: FakeRobot) -> RTDEClasses:
    def maybe_fail() -> None:
        if robot.constructor_failures > 0:
            robot.constructor_failures -= 1
            raise RuntimeError("RTDE control script is not running (robot is protective stopped)")

    class Control:
        def __init__(self, host, frequency=-1.0, *a):
            maybe_fail()
            robot.calls.append(("control", host))

        def moveJ(self, q, speed=1.05, acceleration=1.4, asynchronous=False):
            return robot._motion("moveJ", q, speed, acceleration, asynchronous)

        def moveL(self, pose, speed=0.25, acceleration=1.2, asynchronous=False):
            return robot._motion("moveL", pose, speed, acceleration, asynchronous)

        def getAsyncOperationProgress(self):
            return robot.async_progress()

        def stopL(self, a=10.0, asynchronous=False):
            robot.calls.append(("stopL", a))
            robot.stop_motion()

        def stopJ(self, a=2.0, asynchronous=False):
            robot.calls.append(("stopJ", a))
            robot.stop_motion()

        def setTcp(self, pose):
            robot.calls.append(("setTcp", list(pose)))
            robot.tcp = T_from_ur(pose)
            return robot.connected

        def setPayload(self, mass, cog):
            robot.calls.append(("setPayload", mass, list(cog)))
            return robot.connected

        def teachMode(self):
            robot.calls.append(("teachMode",))
            robot.freedrive = [1] * 6
            return robot.connected and not robot.safety_bits & 0b11111100

        def endTeachMode(self):
            robot.calls.append(("endTeachMode",))
            robot.freedrive = None
            return True

        def freedriveMode(self, free_axes=(1,) * 6, feature=(0.0,) * 6):
            robot.calls.append(("freedriveMode", list(free_axes), list(feature)))
            robot.freedrive = list(free_axes)
            return robot.connected and not robot.safety_bits & 0b11111100

        def endFreedriveMode(self):
            robot.calls.append(("endFreedriveMode",))
            robot.freedrive = None
            return True

        def getInverseKinematicsHasSolution(self, x, qnear=()):
            try:
                kin.ik_nearest(T_from_ur(x) @ invert(robot.tcp), np.asarray(qnear or robot.q))
            except Exception:  # noqa: BLE001 - the double mirrors a bool API
                return False
            return True

        def getInverseKinematics(self, x, qnear=()):
            return list(kin.ik_nearest(T_from_ur(x) @ invert(robot.tcp), np.asarray(qnear or robot.q)))

        def isPoseWithinSafetyLimits(self, pose):
            return True

        def isConnected(self):
            return robot.connected

        def reconnect(self):
            robot.calls.append(("reconnect_control",))
            return robot.connected

        def disconnect(self):
            robot.calls.append(("disconnect",))

        def setWatchdog(self, min_frequency=10.0):
            robot.calls.append(("setWatchdog", min_frequency))
            return True

        def kickWatchdog(self):
            robot.watchdog_kicks += 1
            return True

    class Receive:
        def __init__(self, host, frequency=-1.0, *a):
            maybe_fail()

        def getActualTCPPose(self):
            return robot.tcp_pose()

        def getActualQ(self):
            return list(robot.q)

        def getActualTCPSpeed(self):
            return [0.0] * 6

        def getSafetyStatusBits(self):
            return robot.safety_bits

        def isConnected(self):
            return robot.connected

        def reconnect(self):
            return robot.connected

        def getDigitalInState(self, i):
            return robot.tool_inputs[i - 16] if i >= 16 else False

    class IO:
        def __init__(self, host, *a):
            pass

    return RTDEClasses(Control, Receive, IO)


ROBOTS: dict[str, FakeRobot] = {}


def ur_double_factory(config, ctx):
    """Cell-file factory for ``backend: ur-double``: the real URArm on a FakeRobot by host name."""
    from primitives.ur.arm import URArm

    host = str(config["host"])
    robot = ROBOTS.setdefault(host, FakeRobot())
    if "q_start" in config:
        robot.q = np.asarray(config["q_start"], float)
    tcp = T_from_ur(config["tcp"]) if "tcp" in config else None
    return URArm(host, classes=make_classes(robot), watchdog_hz=20.0, tcp=tcp, retry_delay=0.0)
