"""Pure geometry: rigid transforms, UR pose vectors, camera models, fitting.

Conventions: SI units; poses are 4x4 homogeneous numpy arrays; ``T_a_b`` is the pose of frame b
in frame a and maps points from b to a (``p_a = T_a_b @ p_b``).
"""

from aimm.geometry.transforms import (
    invert,
    make_T,
    rot_x,
    rot_y,
    rot_z,
    rotation_angle,
    rotvec_to_matrix,
    matrix_to_rotvec,
    transform_points,
    T_from_ur,
    T_to_ur,
    pose_error,
)
from aimm.geometry.camera import CameraIntrinsics

__all__ = [
    "invert", "make_T", "rot_x", "rot_y", "rot_z", "rotation_angle", "rotvec_to_matrix",
    "matrix_to_rotvec", "transform_points", "T_from_ur", "T_to_ur", "pose_error",
    "CameraIntrinsics",
]
