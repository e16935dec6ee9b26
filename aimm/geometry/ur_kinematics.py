"""Universal Robots kinematics: forward kinematics and closed-form inverse kinematics.

Why closed form: the UR wrist (three parallel shoulder/elbow/wrist-1 axes, intersecting-ish wrist)
has up to 8 analytic solutions (shoulder left/right x elbow up/down x wrist flip). Enumerating them
lets the caller pick the branch nearest the current joints, so a taught pose never makes the arm
swing through a different configuration, and an unreachable pose is reported with *why* (out of
reach, too close to the base axis, joint limits) before anything moves.

Convention: standard (distal) Denavit-Hartenberg as published by Universal Robots,
``T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``; the base frame is UR's "base" frame (z up, the
frame ``getActualTCPPose`` reports in) and the last frame is the tool flange (z out of the flange).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from aimm.errors import UnreachableError

TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class URParams:
    """DH parameters and joint limits of one UR model (m, rad)."""

    name: str
    d1: float
    a2: float
    a3: float
    d4: float
    d5: float
    d6: float
    q_min: np.ndarray = field(default_factory=lambda: np.full(6, -TWO_PI))
    q_max: np.ndarray = field(default_factory=lambda: np.full(6, TWO_PI))

    @property
    def a(self) -> np.ndarray:
        return np.array([0.0, self.a2, self.a3, 0.0, 0.0, 0.0])

    @property
    def d(self) -> np.ndarray:
        return np.array([self.d1, 0.0, 0.0, self.d4, self.d5, self.d6])

    @property
    def alpha(self) -> np.ndarray:
        return np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])

    @property
    def reach(self) -> float:
        """Max distance from the shoulder to the wrist centre (m)."""
        return abs(self.a2) + abs(self.a3)

    def with_limits(self, q_min, q_max) -> "URParams":
        """Same arm with other joint limits (e.g. a restricted elbow on a crowded platform)."""
        q_min = np.broadcast_to(np.asarray(q_min, dtype=float), (6,)).copy()
        q_max = np.broadcast_to(np.asarray(q_max, dtype=float), (6,)).copy()
        if np.any(q_min >= q_max):
            raise ValueError("joint limits need q_min < q_max for every joint")
        return replace(self, q_min=q_min, q_max=q_max)

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.q_min - tol) and np.all(q <= self.q_max + tol))


#: UR5e, Universal Robots' published DH parameters.
UR5E = URParams("UR5e", d1=0.1625, a2=-0.425, a3=-0.3922, d4=0.1333, d5=0.0997, d6=0.0996)
#: UR10e and UR3e, for cells with other arms.
UR10E = URParams("UR10e", d1=0.1807, a2=-0.6127, a3=-0.57155, d4=0.17415, d5=0.11985, d6=0.11655)
UR3E = URParams("UR3e", d1=0.15185, a2=-0.24355, a3=-0.2132, d4=0.13105, d5=0.08535, d6=0.0921)

MODELS = {"ur5e": UR5E, "ur10e": UR10E, "ur3e": UR3E}


_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)


def _dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    ct, st = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct],
                     [st, ct * ca, -ct * sa, a * st],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def fk_all(q: np.ndarray, params: URParams = UR5E) -> list[np.ndarray]:
    """``T_base_link_i`` for i = 1..6 (the last is the flange)."""
    q = np.asarray(q, dtype=float).reshape(6).tolist()
    a = (0.0, params.a2, params.a3, 0.0, 0.0, 0.0)
    d = (params.d1, 0.0, 0.0, params.d4, params.d5, params.d6)
    T = _dh(q[0], d[0], a[0], _ALPHA[0])
    out = [T]
    for i in range(1, 6):
        T = T @ _dh(q[i], d[i], a[i], _ALPHA[i])
        out.append(T)
    return out


def fk(q: np.ndarray, params: URParams = UR5E) -> np.ndarray:
    """``T_base_flange`` for joint vector q (rad)."""
    return fk_all(q, params)[-1]


def _inv(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _wrap(a: float) -> float:
    """Angle to (-pi, pi]."""
    return -((-float(a) + math.pi) % TWO_PI - math.pi)


@dataclass
class IKResult:
    """All analytic solutions and, when there are none, the reason."""

    solutions: list[np.ndarray]
    reason: str = ""
    singular: list[str] = field(default_factory=list)


def ik_analytic(T_base_flange: np.ndarray, params: URParams = UR5E, q6_default: float = 0.0,
                tol: float = 1e-6, verify: bool = True) -> IKResult:
    """The (up to 8) analytic solutions in (-pi, pi], ignoring joint limits, each verified by FK.

    At the wrist singularity (q5 = 0 or pi: joints 4 and 6 aligned) q6 is not determined; it is set
    to ``q6_default`` (callers pass the current q6 so the wrist does not spin).
    """
    T = np.asarray(T_base_flange, dtype=float)
    p = T[:3, 3].tolist()
    d1, a2, a3, d4, d5, d6 = params.d1, params.a2, params.a3, params.d4, params.d5, params.d6
    singular: list[str] = []
    Ti = _inv(T)
    Xi, Yi = Ti[:3, 0].tolist(), Ti[:3, 1].tolist()

    # wrist centre (origin of frame 5) = flange - d6 * z_flange
    p05 = (T[:3, 3] - d6 * T[:3, 2]).tolist()
    r = float(math.hypot(p05[0], p05[1]))
    if r < abs(d4) - 1e-12:
        return IKResult([], f"wrist centre {r:.3f} m from the base axis, closer than the shoulder "
                            f"offset {abs(d4):.4f} m (shoulder singularity region)")
    if r - abs(d4) < 1e-6:
        singular.append("shoulder")
    psi = math.atan2(p05[1], p05[0])
    phi = math.acos(max(-1.0, min(1.0, d4 / r)))
    q1s = [psi + phi + math.pi / 2, psi - phi + math.pi / 2]

    sols: list[np.ndarray] = []
    reach_fail = ""
    for q1 in q1s:
        s1, c1 = math.sin(q1), math.cos(q1)
        c5 = (p[0] * s1 - p[1] * c1 - d4) / d6
        if abs(c5) > 1.0 + 1e-9:
            reach_fail = "wrist cannot orient the flange (|cos q5| > 1)"
            continue
        c5 = max(-1.0, min(1.0, float(c5)))
        a5 = math.acos(c5)
        for q5 in (a5, -a5):
            s5 = math.sin(q5)
            if abs(s5) < 1e-7:
                if "wrist" not in singular:
                    singular.append("wrist")
                q6 = q6_default
            else:
                # from T_flange_base = inv(T): its x and y columns
                X = Xi
                Y = Yi
                q6 = math.atan2((-X[1] * s1 + Y[1] * c1) / s5, (X[0] * s1 - Y[0] * c1) / s5)
            T01 = _dh(q1, d1, 0.0, math.pi / 2)
            T45 = _dh(q5, d5, 0.0, -math.pi / 2)
            T56 = _dh(q6, d6, 0.0, 0.0)
            T14 = _inv(T01) @ T @ _inv(T45 @ T56)
            px, py = float(T14[0, 3]), float(T14[1, 3])
            c3 = (px * px + py * py - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
            if abs(c3) > 1.0 + 1e-9:
                dist = float(math.hypot(px, py))
                reach_fail = (f"out of reach: wrist is {dist:.3f} m from the shoulder, the arm "
                              f"reaches {abs(a2) + abs(a3):.3f} m" if c3 > 0 else
                              f"too close: wrist is {dist:.3f} m from the shoulder, the arm folds to "
                              f"{abs(abs(a2) - abs(a3)):.3f} m")
                continue
            c3 = max(-1.0, min(1.0, float(c3)))
            if 1.0 - abs(c3) < 1e-9 and "elbow" not in singular:
                singular.append("elbow")
            a3ang = math.acos(c3)
            for q3 in (a3ang, -a3ang):
                s3 = math.sin(q3)
                q2 = math.atan2(py, px) - math.atan2(a3 * s3, a2 + a3 * c3)
                q234 = math.atan2(float(T14[1, 0]), float(T14[0, 0]))
                q4 = q234 - q2 - q3
                q = np.array([_wrap(v) for v in (q1, q2, q3, q4, q5, q6)])
                sols.append(q)

    if not verify:
        return IKResult(sols, "" if sols else reach_fail, singular)
    good = []
    for q in sols:
        Tq = fk(q, params)
        if np.linalg.norm(Tq[:3, 3] - T[:3, 3]) < tol and np.linalg.norm(Tq[:3, :3] - T[:3, :3]) < 1e-5:
            if not any(float(np.max(np.abs(q - g))) < 1e-9 for g in good):
                good.append(q)
    if not good and not reach_fail:
        reach_fail = "no analytic solution reproduces the pose (numerically degenerate)"
    return IKResult(good, "" if good else reach_fail, singular)


def _limit_variants(q: np.ndarray, params: URParams) -> list[np.ndarray]:
    """Every 2*pi-shift of each joint that lies within the joint limits."""
    options = []
    for i, v in enumerate(q):
        vals = [v + k * TWO_PI for k in (-2, -1, 0, 1, 2)]
        vals = [x for x in vals if params.q_min[i] - 1e-9 <= x <= params.q_max[i] + 1e-9]
        if not vals:
            return []
        options.append(vals)
    out = [np.zeros(6)]
    for i, vals in enumerate(options):
        nxt = []
        for base in out:
            for x in vals:
                b = base.copy()
                b[i] = x
                nxt.append(b)
        out = nxt
    return out


def _nearest_turn(q: np.ndarray, q_ref: np.ndarray, params: URParams) -> np.ndarray | None:
    """Per joint, the 2*pi-turn of q nearest q_ref that lies within the limits (None if none).

    The joint distance is separable, so the per-joint choice is the global nearest variant.
    """
    v = q + TWO_PI * np.round((q_ref - q) / TWO_PI)
    if np.all(v >= params.q_min - 1e-9) and np.all(v <= params.q_max + 1e-9):
        return v
    out = np.empty(6)
    for i in range(6):
        k0 = np.round((q_ref[i] - q[i]) / TWO_PI)
        best = None
        for k in (k0, k0 - 1, k0 + 1, k0 - 2, k0 + 2):
            v = q[i] + k * TWO_PI
            if params.q_min[i] - 1e-9 <= v <= params.q_max[i] + 1e-9:
                if best is None or abs(v - q_ref[i]) < abs(best - q_ref[i]):
                    best = v
        if best is None:
            return None
        out[i] = best
    return out


def ik(T_base_flange: np.ndarray, params: URParams = UR5E, q_near: np.ndarray | None = None,
       all_turns: bool = False) -> list[np.ndarray]:
    """All analytic solutions within the joint limits.

    Each solution is given once, as the 2*pi-turn variant nearest ``q_near`` (default zeros);
    ``all_turns=True`` lists every variant within the limits instead. Sorted by distance to q_near.
    """
    q_ref = np.zeros(6) if q_near is None else np.asarray(q_near, dtype=float).reshape(6)
    res = ik_analytic(T_base_flange, params, q6_default=float(q_ref[5]))
    out: list[np.ndarray] = []
    for q in res.solutions:
        if all_turns:
            out.extend(_limit_variants(q, params))
        else:
            v = _nearest_turn(q, q_ref, params)
            if v is not None:
                out.append(v)
    out.sort(key=lambda v: _joint_distance(v, q_ref))
    return out


_W = np.array([2.0, 2.0, 1.5, 1.0, 1.0, 1.0])


def _joint_distance(q: np.ndarray, q_ref: np.ndarray) -> float:
    # the shoulder moves more mass than the wrist: weight big joints more
    return float(np.dot(_W, np.abs(q - q_ref)))


def ik_nearest(T_base_flange: np.ndarray, q_near: np.ndarray, params: URParams = UR5E) -> np.ndarray:
    """The solution (within joint limits) nearest ``q_near``; raises UnreachableError with a reason."""
    q_near = np.asarray(q_near, dtype=float).reshape(6)
    T = np.asarray(T_base_flange, dtype=float)
    # fast path: rank the unverified candidates, verify only the chosen one by FK
    res = ik_analytic(T, params, q6_default=float(q_near[5]), verify=False)
    ranked = []
    if res.solutions:
        S = np.array(res.solutions)
        V = S + TWO_PI * np.round((q_near - S) / TWO_PI)
        inside = np.all((V >= params.q_min - 1e-9) & (V <= params.q_max + 1e-9), axis=1)
        for i in range(len(S)):
            v = V[i] if inside[i] else _nearest_turn(S[i], q_near, params)
            if v is not None:
                ranked.append((_joint_distance(v, q_near), v))
        ranked.sort(key=lambda x: x[0])
    for _, v in ranked:
        Tq = fk(v, params)
        if np.linalg.norm(Tq[:3, 3] - T[:3, 3]) < 1e-6 and np.linalg.norm(Tq[:3, :3] - T[:3, :3]) < 1e-5:
            return v
    if not res.solutions:
        raise UnreachableError(f"pose unreachable for {params.name}: {res.reason}")
    if not ranked:
        raise UnreachableError(f"pose unreachable for {params.name}: all {len(res.solutions)} "
                               f"solutions violate the joint limits")
    raise UnreachableError(f"pose unreachable for {params.name}: no solution reproduces the pose "
                           f"(numerically degenerate or not a rigid transform)")


def jacobian(q: np.ndarray, params: URParams = UR5E) -> np.ndarray:
    """Geometric Jacobian (6x6, rows vx vy vz wx wy wz) of the flange in the base frame."""
    Ts = [np.eye(4)] + fk_all(q, params)
    pe = Ts[-1][:3, 3]
    J = np.zeros((6, 6))
    for i in range(6):
        z = Ts[i][:3, 2]
        o = Ts[i][:3, 3]
        J[:3, i] = np.cross(z, pe - o)
        J[3:, i] = z
    return J


def manipulability(q: np.ndarray, params: URParams = UR5E) -> float:
    """Yoshikawa measure sqrt(det(J J^T)): 0 at a singularity."""
    J = jacobian(q, params)
    return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))
