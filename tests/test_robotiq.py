"""Robotiq 2F backend against the emulator over a real serial stack (socat pty pair + pymodbus)."""

from __future__ import annotations

import pytest

from aimm.errors import DeviceError
from primitives.robotiq.emulator import GripperEmulator
from primitives.robotiq.gripper import RobotiqGripper
from primitives.robotiq.registers import Command, Status, crc16_modbus
from tests.serial_pty import PtyPair


def test_crc_matches_published_frames():
    frame = bytes.fromhex("091003E800030600000000000000")[:-1]
    assert crc16_modbus(bytes.fromhex("091003E8000306000000000000")) == bytes.fromhex("7330")
    assert crc16_modbus(bytes.fromhex("090307D00001")) == bytes.fromhex("85CF")
    assert len(frame) == 13


def test_command_and_status_round_trip():
    cmd = Command(activate=True, go=True, position=255, speed=255, force=255)
    assert cmd.registers() == [0x0900, 0x00FF, 0xFFFF]  # the manual's "close" example
    assert Command.from_registers(cmd.registers()) == cmd
    st = Status.from_registers([0xF900, 0x00FF, 0xBD00])
    assert st.activated and st.going and int(st.activation) == 3 and int(st.object) == 3
    assert st.position == 0xBD and st.position_request == 0xFF
    with pytest.raises(ValueError):
        Command(position=300).registers()


@pytest.fixture
def rig(tmp_path):
    pty = PtyPair(tmp_path)
    emu = GripperEmulator(pty.a, object_width=0.040).start()
    grip = RobotiqGripper(pty.b, timeout=0.2, retries=1, motion_timeout=3.0)
    yield emu, grip
    grip.close()
    emu.stop()
    pty.close()


def test_activate_grasp_open(rig):
    emu, grip = rig
    grip.activate()
    assert grip.status().activated
    res = grip.grasp(0.0, speed=0.15, force=40)
    assert res.object_detected
    assert res.width == pytest.approx(0.040, abs=0.001)
    res = grip.open()
    assert not res.object_detected and res.width == pytest.approx(0.085, abs=1e-3)
    emu.object_width = None
    res = grip.grasp(0.0)
    assert not res.object_detected and res.width == pytest.approx(0.0, abs=1e-3)


def test_action_before_activation_is_refused(rig):
    _, grip = rig
    with pytest.raises(DeviceError, match="not activated"):
        grip.grasp(0.0)


def test_timeout_is_a_clear_error(rig):
    emu, grip = rig
    grip.activate()
    emu.inject = "timeout"
    with pytest.raises(DeviceError, match="no reply from the gripper"):
        grip.status()
    emu.inject = None
    assert grip.status().activated  # recovers once the gripper answers again


def test_crc_error_is_named(rig):
    emu, grip = rig
    grip.activate()
    emu.inject = "crc"
    with pytest.raises(DeviceError, match="CRC error"):
        grip.status()


def test_fault_code_is_decoded(rig):
    emu, grip = rig
    grip.activate()
    emu.fault = 0x0E
    with pytest.raises(DeviceError, match="0x0E: overcurrent"):
        grip.grasp(0.0)
    assert "overcurrent" in grip.status().fault
