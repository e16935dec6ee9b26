"""Calibration math (camera intrinsics, laser-camera, robot-laser, ...): pure, imports no devices."""
