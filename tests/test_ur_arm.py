"""URArm against a test double of ur_rtde (and, with AIMM_UR_HOST set, a real robot or URSim)."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from aimm.errors import DeviceError, SafetyStopError, UnreachableError
from aimm.geometry.transforms import T_from_ur, make_T, pose_error
from primitives.interfaces import FreeAxes
from primitives.ur.arm import URArm
from tests.ur_rtde_double import FakeRobot, make_classes


@pytest.fixture
def robot():
    return FakeRobot()


@pytest.fixture
def arm(robot):
    a = URArm("10.0.0.2", classes=make_classes(robot), watchdog_hz=50.0, retry_delay=0.01)
    yield a
    a.close()


def test_moves_go_through_moveL_and_moveJ(arm, robot):
    start = arm.pose()
    target = start.copy()
    target[:3, 3] += [0.05, -0.02, 0.03]
    arm.move_linear(target, speed=0.1, acceleration=0.5)
    name, pose, speed, accel = robot.motions[-1]
    assert name == "moveL" and speed == 0.1 and accel == 0.5
    assert pose_error(arm.pose(), target)[0] < 1e-6
    q = arm.joints() + 0.1
    arm.move_joints(q, speed=0.5)
    assert robot.motions[-1][0] == "moveJ"
    assert np.allclose(arm.joints(), q)


def test_tcp_payload_and_hand_guiding(arm, robot):
    T = make_T(t=[0, 0, 0.15])
    arm.set_tcp(T)
    assert ("setTcp", [0.0, 0.0, 0.15, 0.0, 0.0, 0.0]) in robot.calls
    arm.set_payload(1.2, [0, 0, 0.05])
    assert robot.calls[-1] == ("setPayload", 1.2, [0.0, 0.0, 0.05])
    arm.start_hand_guiding(FreeAxes.TRANSLATIONS)
    assert robot.calls[-1][0] == "freedriveMode" and robot.calls[-1][1] == [1, 1, 1, 0, 0, 0]
    assert arm.status().hand_guiding
    arm.stop_hand_guiding()
    assert robot.calls[-1] == ("endFreedriveMode",)
    arm.start_hand_guiding()
    assert robot.calls[-1] == ("teachMode",)
    arm.stop_hand_guiding()
    assert robot.calls[-1] == ("endTeachMode",)


def test_protective_stop_mid_motion_is_a_safety_failure_and_blocks_further_motion(arm, robot):
    robot.protective_stop_after = 1
    target = arm.pose()
    target[2, 3] -= 0.05
    arm.move_linear(target)
    target[2, 3] -= 0.05
    with pytest.raises(SafetyStopError, match="protective stop.*never unlocks"):
        arm.move_linear(target)
    n = len(robot.motions)
    with pytest.raises(SafetyStopError):
        arm.move_joints(arm.joints())
    assert len(robot.motions) == n  # refused before anything was sent
    st = arm.status()
    assert st.protective_stop and not st.ok
    assert not any(c[0] in ("unlockProtectiveStop",) for c in robot.calls)


def test_silent_connection_loss_is_detected_and_blocks_commands(arm, robot):
    robot.connected = False
    deadline = time.monotonic() + 2
    while arm.status().connected and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not arm.status().connected
    n = len(robot.calls)
    with pytest.raises(DeviceError, match="state unknown"):
        arm.move_joints(arm.joints())
    assert not robot.motions[n:]
    robot.connected = True
    arm.reconnect()
    arm.move_joints(arm.joints())
    assert robot.motions[-1][0] == "moveJ"


def test_watchdog_is_configured_and_kicked(arm, robot):
    assert ("setWatchdog", 50.0) in robot.calls
    time.sleep(0.1)
    assert robot.watchdog_kicks > 0


def test_constructor_failures_are_retried_then_explained(robot):
    robot.constructor_failures = 1
    a = URArm("h", classes=make_classes(robot), retry_delay=0.0, watchdog_hz=0)
    a.close()
    robot.constructor_failures = 5
    with pytest.raises(DeviceError, match="teach pendant"):
        URArm("h", classes=make_classes(robot), connect_retries=2, retry_delay=0.0)


def test_ik_and_tool_button(arm, robot):
    far = make_T(t=[3.0, 0, 0.5])
    assert not arm.can_reach(far)
    with pytest.raises(UnreachableError):
        arm.inverse_kinematics(far)
    assert arm.can_reach(arm.pose())
    assert not arm.tool_digital_input()
    robot.tool_inputs[0] = True
    assert arm.tool_digital_input()


@pytest.mark.hardware
@pytest.mark.skipif(not os.environ.get("AIMM_UR_HOST"), reason="set AIMM_UR_HOST to a robot or URSim")
def test_live_robot_status_and_small_move():
    arm = URArm(os.environ["AIMM_UR_HOST"])
    try:
        st = arm.status()
        assert st.connected, st.message
        T = arm.pose()
        assert np.isfinite(T).all()
        target = T.copy()
        target[2, 3] += 0.01
        arm.move_linear(target, speed=0.05)
        assert pose_error(arm.pose(), target)[0] < 1e-3
        arm.move_linear(T, speed=0.05)
        assert T_from_ur(arm._r.getActualTCPPose()).shape == (4, 4)
    finally:
        arm.close()


def test_tool_input_is_an_operator_confirm_button(arm, robot):
    import threading

    from primitives.operator.button import ButtonOperator

    op = ButtonOperator.from_arm(arm, poll_period=0.005, timeout=2.0, notify_fn=lambda m: None)

    def press():
        time.sleep(0.05)
        robot.tool_inputs[0] = True
        time.sleep(0.05)
        robot.tool_inputs[0] = False

    threading.Thread(target=press).start()
    assert op.guide(arm, "place the TCP and press the tool button", FreeAxes.ROTATIONS)
    assert ("freedriveMode", [0, 0, 0, 1, 1, 1], [0.0] * 6) in robot.calls
    assert robot.calls[-1] == ("endFreedriveMode",)


def test_stop_from_another_thread_ends_a_running_motion(arm, robot):
    import threading

    from aimm.errors import MotionStoppedError

    robot.motion_duration = 5.0
    target = arm.pose()
    target[2, 3] += 0.05
    threading.Timer(0.1, arm.stop).start()
    t0 = time.monotonic()
    with pytest.raises(MotionStoppedError):
        arm.move_linear(target)
    assert time.monotonic() - t0 < 2.0
    assert ("stopL", 2.0) in robot.calls
    robot.motion_duration = 0.0
    arm.move_linear(target)  # the next motion runs normally


def test_protective_stop_while_moving_is_noticed_by_polling(arm, robot):
    robot.motion_duration = 0.3
    robot.protective_stop_after = 0
    target = arm.pose()
    with pytest.raises(SafetyStopError, match="moveL interrupted by protective stop"):
        arm.move_linear(target)


def test_a_requested_stop_is_a_cancellation_not_a_fault():
    from aimm.errors import MotionStoppedError
    from skills.failures import Category, from_exception

    assert from_exception(MotionStoppedError("moveL stopped on request")).category is Category.CANCELLED
