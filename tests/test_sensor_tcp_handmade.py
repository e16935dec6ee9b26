"""`aimm calibrate sensor-tcp` on a dataset folder written by hand, with no AIMM code: own ray
casting, YAML written as text (comments, keys in another order), CSV with an extra column and
empty cells for missing returns, profiles in a sub-folder — and the paper's exact protocol:
in the rotation phase the flange *position* is locked (rotations about the flange only), so the
rotations are small (a few degrees) before the sphere leaves the laser line."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from aimm.cli import main

R_BALL = 0.0127
C_TRUE = np.array([0.61, 0.12, 0.21])


def _T(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


T_FS_TRUE = _T(Rotation.from_euler("xyz", [4, -7, 95], degrees=True).as_matrix(),
               np.array([0.035, -0.012, 0.062]))


def _write_dataset(folder: Path, seed: int) -> None:
    rng = np.random.default_rng(seed)
    table_z = C_TRUE[2] - R_BALL - 0.03

    def profile(T_bf):
        T = T_bf @ T_FS_TRUE
        th = np.linspace(-0.25, 0.25, 640)
        d = np.column_stack([np.sin(th), np.zeros_like(th), np.cos(th)]) @ T[:3, :3].T
        oc = T[:3, 3] - C_TRUE
        b = d @ oc
        disc = b * b - (oc @ oc - R_BALL ** 2)
        t = np.where(disc > 0, -b - np.sqrt(np.abs(disc)), np.inf)
        tp = (table_z - T[2, 3]) / d[:, 2]
        t = np.where(np.isfinite(t), t, np.where(tp > 0, tp, np.inf))
        t = t + rng.normal(0, 8e-6, len(t))
        x, z = t * np.sin(th), t * np.cos(th)
        ok = np.isfinite(t) & (z < 0.25)
        stray = rng.random(len(t)) < 0.01
        z = np.where(stray, rng.uniform(0.05, 0.2, len(t)), z)
        x = np.where(stray, z * np.tan(th), x)
        return x, z, ok | stray

    def sphere_in_sensor(T_bf):
        T = T_bf @ T_FS_TRUE
        return T[:3, :3].T @ (C_TRUE - T[:3, 3])

    def jitter(T):  # the physical pose differs from the reported one (10 um, 30 urad)
        return T @ _T(Rotation.from_rotvec(rng.normal(0, 3e-5, 3)).as_matrix(),
                      rng.normal(0, 1e-5, 3))

    R_bs = Rotation.from_euler("xyz", [180, 8, -20], degrees=True).as_matrix()
    records = []
    for _ in range(12):  # translations only: one orientation, the sphere on both sides
        S = np.array([rng.uniform(-0.006, 0.006),
                      rng.choice([-1, 1]) * rng.uniform(0.35, 0.75) * R_BALL,
                      rng.uniform(0.10, 0.14)])
        records.append(("translation", _T(R_bs, C_TRUE - R_bs @ S) @ np.linalg.inv(T_FS_TRUE)))
    T_piv = records[0][1]
    n_rot = 0
    while n_rot < 12:  # rotations only, about the flange (its position locked)
        w = rng.normal(size=3)
        w *= rng.uniform(0.01, 0.06) / np.linalg.norm(w)
        T = _T(T_piv[:3, :3] @ Rotation.from_rotvec(w).as_matrix(), T_piv[:3, 3])
        S = sphere_in_sensor(T)
        if 0.3 * R_BALL < abs(S[1]) < 0.8 * R_BALL and abs(S[0]) < 0.01:
            records.append(("rotation", T))
            n_rot += 1
    (folder / "scans").mkdir(parents=True)
    lines = ["# hand-written: no AIMM code made this file", "records:"]
    for i, (phase, T) in enumerate(records):
        x, z, ok = profile(jitter(T))
        rows = [f"{a:.8f},{b:.8f},100" if k else ",,0" for a, b, k in zip(x, z, ok)]
        (folder / f"scans/p{i:02d}.csv").write_text("x,z,intensity\n" + "\n".join(rows) + "\n")
        v = list(T[:3, 3]) + list(Rotation.from_matrix(T[:3, :3]).as_rotvec())
        lines += [f"- phase: {phase}", "  flange_pose: [" + ", ".join(f"{a:.9f}" for a in v) + "]",
                  f"  profile: scans/p{i:02d}.csv"]
    lines.append(f"sphere_radius: {R_BALL}   # a 1 in ball")
    (folder / "dataset.yaml").write_text("\n".join(lines) + "\n")


def _run(capsys, folder: Path, method: str) -> dict:
    assert main(["calibrate", "sensor-tcp", str(folder), "--method", method, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def _errors(out: dict) -> tuple[float, float]:
    T = np.array(out["T_flange_sensor"])
    dt = float(np.linalg.norm(T[:3, 3] - T_FS_TRUE[:3, 3]))
    dr = Rotation.from_matrix(T[:3, :3].T @ T_FS_TRUE[:3, :3]).magnitude()
    return dt, math.degrees(dr)


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("handmade")
    for seed in (0, 1):
        _write_dataset(root / f"ds{seed}", seed)
    return root


@pytest.mark.parametrize("seed", [0, 1])
def test_hand_written_dataset_paper_protocol(folders, capsys, seed):
    # seed 1 once made the seed method pick a mixed rotation-phase sign assignment (58 mm off)
    ds = folders / f"ds{seed}"
    seed_out, joint_out = _run(capsys, ds, "seed"), _run(capsys, ds, "joint")
    for out in (seed_out, joint_out):
        assert out["records_used"] == 24 and out["rms_m"] < 20e-6
        assert np.asarray(out["T_flange_sensor"]).shape == (4, 4)
    s_dt, s_dr = _errors(seed_out)
    j_dt, j_dr = _errors(joint_out)
    # rotation: from the translation phase, well determined; translation: from rotations of a
    # few degrees only, so ~0.1-0.4 mm (the paper's protocol's weakness) — and the joint
    # method's reported 1-sigma says so
    assert s_dr < 0.1 and j_dr < 0.05
    assert s_dt < 0.6e-3 and j_dt < 0.3e-3 and j_dt < s_dt
    std = joint_out["uncertainty"]["std_translation_norm_m"]
    assert j_dt < 3 * std and std < 1e-3
    c = np.asarray(joint_out["sphere_centre_base"])
    assert np.linalg.norm(c - C_TRUE) < 0.3e-3
    # every point off the sphere (table, strays, missing cells) is out of the inliers
    assert all(r["inliers"] < r["points"] for r in joint_out["per_record"])


@pytest.mark.parametrize("method", ["seed", "joint"])
@pytest.mark.parametrize("radius", [0.0125, 0.0129])
def test_radius_off_by_0_2_mm_is_refused_by_both_methods(folders, tmp_path, capsys, method,
                                                         radius):
    """Every circle still fits a 12.9 mm ball (and a 12.5 mm one for most profiles), so only a
    free-radius re-fit shows it; the seed method used to return a TCP with mm residuals."""
    import shutil

    ds = tmp_path / "ds"
    shutil.copytree(folders / "ds0", ds)
    y = ds / "dataset.yaml"
    y.write_text(y.read_text().replace(f"sphere_radius: {R_BALL}", f"sphere_radius: {radius}"))
    rc = main(["calibrate", "sensor-tcp", str(ds), "--method", method, "--json"])
    err = capsys.readouterr().err
    n = len(y.read_text().splitlines())
    assert rc == 1
    assert f"{y}:{n}: sphere_radius {radius * 1e3:.3f} mm does not fit" in err
    assert "sphere of 12.70" in err  # the radius the profiles do fit, from the clean arcs
