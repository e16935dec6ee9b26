"""The simulated cell: a seeded world with ground truth, and sim backends of every device.

``scene``      scene objects (shapes, materials, textures) with their true poses
``world``      SimWorld: scene + robot base + stations, loaded from a cell YAML
``kinematics`` lives in ``aimm.geometry.ur_kinematics`` (pure math)
one module per simulated device (arm, gripper, rgbd, zoom camera, laser, profiler, platform)
"""
