"""UR5e kinematics: FK against published geometry, IK round trips, branches, limits, reasons."""

import numpy as np
import pytest

from aimm.errors import UnreachableError
from aimm.geometry import ur_kinematics as urk
from aimm.geometry.transforms import make_T, pose_error, rot_x


def test_published_dh_parameters():
    p = urk.UR5E
    assert (p.d1, p.a2, p.a3, p.d4, p.d5, p.d6) == (0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996)


def test_fk_zero_pose_matches_geometry():
    # all joints zero: arm stretched along -x, flange at x = a2 + a3, y = -(d4 + d6)... UR layout
    T = urk.fk(np.zeros(6))
    p = urk.UR5E
    np.testing.assert_allclose(T[:3, 3], [p.a2 + p.a3, -(p.d4 + p.d6), p.d1 - p.d5], atol=1e-12)


def test_ik_round_trip_random_poses():
    rng = np.random.default_rng(42)
    n_found = 0
    for _ in range(300):
        q = rng.uniform(-np.pi, np.pi, 6)
        T = urk.fk(q)
        sols = urk.ik(T, q_near=q)
        assert sols, "a pose produced by FK must be reachable"
        # every returned solution reproduces the pose
        for s in sols:
            dt, dr = pose_error(urk.fk(s), T)
            assert dt < 1e-7 and dr < 1e-7
        # the generating joints are among the solutions (up to 2*pi turns)
        assert any(np.allclose(s, q, atol=1e-6) for s in sols)
        n_found += len(sols)
        # nearest solution to q is q itself
        np.testing.assert_allclose(urk.ik_nearest(T, q), q, atol=1e-6)
    assert n_found / 300 > 6.0  # most generic poses have 8 branches


def test_eight_branches_are_distinct():
    q = np.array([0.3, -1.2, 1.4, -0.8, 1.1, 0.4])
    res = urk.ik_analytic(urk.fk(q))
    assert len(res.solutions) == 8
    for i in range(8):
        for j in range(i + 1, 8):
            assert np.max(np.abs(res.solutions[i] - res.solutions[j])) > 1e-3


def test_nearest_choice_prefers_close_branch_and_turns():
    q = np.array([0.3, -1.2, 1.4, -0.8, 1.1, 0.4])
    T = urk.fk(q)
    q_near = q + np.array([-2 * np.pi, 0, 0, 0, 0, -2 * np.pi]) + 0.01
    s = urk.ik_nearest(T, q_near)
    np.testing.assert_allclose(s, q + np.array([-2 * np.pi, 0, 0, 0, 0, -2 * np.pi]), atol=1e-6)


def test_out_of_reach_reason():
    with pytest.raises(UnreachableError, match="out of reach"):
        urk.ik_nearest(make_T(rot_x(np.pi), [1.2, 0.0, 0.3]), np.zeros(6))


def test_shoulder_singularity_region_reason():
    # wrist centre on the base axis: closer than d4 to it
    T = make_T(np.eye(3), [0.0, 0.0, 0.5 - 0.0996])
    T[:3, 3] = [0.0, 0.0, 0.6]
    with pytest.raises(UnreachableError, match="shoulder"):
        urk.ik_nearest(T, np.zeros(6))


def test_wrist_singularity_keeps_q6():
    q = np.array([0.5, -1.3, 1.2, -0.4, 0.0, 0.7])  # q5 = 0: joints 4 and 6 aligned
    T = urk.fk(q)
    s = urk.ik_nearest(T, q)
    dt, dr = pose_error(urk.fk(s), T)
    assert dt < 1e-7 and dr < 1e-6
    assert abs(s[5] - q[5]) < 1e-9  # q6 taken from the current joints: the wrist does not spin
    assert "wrist" in urk.ik_analytic(T, q6_default=q[5]).singular


def test_joint_limits_filter_and_reason():
    q = np.array([0.3, -1.2, 1.4, -0.8, 1.1, 0.4])
    T = urk.fk(q)
    tight = urk.UR5E.with_limits(np.full(6, -0.2), np.full(6, 0.2))
    assert urk.ik(T, tight) == []
    with pytest.raises(UnreachableError, match="joint limits"):
        urk.ik_nearest(T, q, tight)
    elbow_up_only = urk.UR5E.with_limits([-6.28, -6.28, 0.0, -6.28, -6.28, -6.28], np.full(6, 6.28))
    for s in urk.ik(T, elbow_up_only, all_turns=True):
        assert s[2] >= 0 and elbow_up_only.within_limits(s)


def test_default_limits_are_two_pi():
    np.testing.assert_allclose(urk.UR5E.q_max, 2 * np.pi)
    np.testing.assert_allclose(urk.UR5E.q_min, -2 * np.pi)
    with pytest.raises(ValueError):
        urk.UR5E.with_limits(np.ones(6), np.zeros(6))


def test_jacobian_matches_finite_differences():
    q = np.array([0.2, -1.0, 1.3, -0.7, 0.9, 0.1])
    J = urk.jacobian(q)
    eps = 1e-6
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = eps
        dp = (urk.fk(q + dq)[:3, 3] - urk.fk(q - dq)[:3, 3]) / (2 * eps)
        np.testing.assert_allclose(J[:3, i], dp, atol=1e-6)
    assert urk.manipulability(q) > 1e-3
    assert urk.manipulability(np.array([0.2, -1.0, 1.3, -0.7, 0.0, 0.1])) < 1e-9
