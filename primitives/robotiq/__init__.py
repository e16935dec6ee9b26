"""Robotiq 2F-85 / 2F-140 adaptive grippers over Modbus RTU (pymodbus over pyserial).

``registers`` is the pure register map (encode commands, decode status); ``gripper`` the device
backend; ``emulator`` a pymodbus serial server that plays the gripper for tests.
"""
