"""Profile datasets: the on-disk contract between whoever records profiles and the solvers.

Why a folder of plain files: any tool (our skill, a UR script, a spreadsheet export from the
sensor vendor's software) can write it, and a human can read it. Layout::

    DATASET/
      dataset.yaml      # {sphere_radius: METRES, records: [{phase, flange_pose, profile}, ...]}
      profiles/000.csv  # header "x,z", metres, sensor frame (laser plane y = 0, z = range)

``phase`` is ``translation`` / ``rotation`` / ``free`` for TCP calibration and ``scan`` for
metrology; ``flange_pose`` is the UR vector ``[x, y, z, rx, ry, rz]`` of the flange in the base.
Every problem is reported as ``FILE:LINE:COL: what is wrong`` before any computation runs.

This module also holds an exact synthetic generator (analytic ray/sphere, ray/plane and
ray/cylinder intersections, range noise, robot repeatability, stray returns). It deliberately
shares no code with the simulated cell's ray caster, so tests can check the solvers against data
that did not come from the sim's code path.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from aimm.errors import InputFileError, Problem
from aimm.geometry.transforms import T_from_ur, T_to_ur, invert, make_T, rotvec_to_matrix
from aimm.yamlio import LocDict, LocList, atomic_write_text, dump_yaml, load_yaml, problem, to_plain

CALIBRATION_PHASES = ("translation", "rotation", "free")
PHASES = CALIBRATION_PHASES + ("scan",)
DATASET_FILE = "dataset.yaml"

__all__ = [
    "PHASES", "CALIBRATION_PHASES", "ProfileRecord", "ProfileDataset", "load_dataset",
    "load_profile_csv", "write_profile_csv", "write_dataset", "SynthProfiler", "SynthScene",
    "synth_profile", "synth_calibration_dataset", "synth_scan_records", "plan_calibration_poses",
]


@dataclass
class ProfileRecord:
    """One profile and the flange pose it was taken at."""

    phase: str
    T_base_flange: np.ndarray  # 4x4
    points: np.ndarray  # (N, 2) x, z in the sensor frame (finite values only)
    index: int = 0
    line: int | None = None  # line of the record in dataset.yaml (for messages)
    profile_path: Path | None = None

    def where(self, yaml_path: Path | str | None = None) -> str:
        """``dataset.yaml:LINE`` (or ``record N``) for messages."""
        if yaml_path is not None and self.line is not None:
            return f"{yaml_path}:{self.line}"
        return f"record {self.index}"


@dataclass
class ProfileDataset:
    records: list[ProfileRecord]
    sphere_radius: float | None = None
    folder: Path | None = None
    radius_line: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)  # other top-level keys (plain data)

    def __post_init__(self) -> None:
        # records built in memory may all carry index 0: indices must identify records
        if len({r.index for r in self.records}) != len(self.records):
            for i, r in enumerate(self.records):
                r.index = i

    @property
    def yaml_path(self) -> Path | None:
        return self.folder / DATASET_FILE if self.folder is not None else None

    def where(self, record: ProfileRecord) -> str:
        return record.where(self.yaml_path)

    def where_radius(self) -> str:
        if self.yaml_path is None:
            return "sphere_radius"
        return f"{self.yaml_path}:{self.radius_line}" if self.radius_line else str(self.yaml_path)

    def by_phase(self, phase: str) -> list[ProfileRecord]:
        return [r for r in self.records if r.phase == phase]


# ------------------------------------------------------------------------------------ CSV


def load_profile_csv(path: str | Path) -> np.ndarray:
    """Read a profile CSV (header with columns ``x`` and ``z``, metres) -> (N, 2) finite points.

    Empty cells and ``nan`` mark invalid points (no return) and are dropped.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # -sig: spreadsheet exports start with a BOM
    except FileNotFoundError:
        raise InputFileError.at(path, "profile file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputFileError.at(path, f"cannot read profile: {e}") from None
    lines = text.splitlines()
    if not lines:
        raise InputFileError.at(path, "empty profile file: expected a header line 'x,z'", 1, 1)
    header = [h.strip().lower() for h in lines[0].split(",")]
    if "x" not in header or "z" not in header:
        raise InputFileError.at(path, f"header must name columns x and z (metres), got {lines[0]!r}",
                                1, 1)
    ix, iz = header.index("x"), header.index("z")
    numbers = [n for n, ln in enumerate(lines[1:], start=2) if ln.strip()]  # file line of each row
    body = [lines[n - 1] for n in numbers]
    try:
        data = (np.loadtxt(body, delimiter=",", usecols=(ix, iz), dtype=float, ndmin=2)
                if body else np.zeros((0, 2)))
    except ValueError:
        data = _parse_rows(path, lines, ix, iz)
    data = data.reshape(-1, 2)
    finite = np.all(np.isfinite(data), axis=1)
    big = finite & (np.abs(np.where(np.isfinite(data), data, 0.0)).max(axis=1) > 10.0)
    if big.any():
        k = int(np.argmax(big))
        raise InputFileError.at(path, f"values up to {np.abs(data[finite]).max():.1f} look like "
                                      "millimetres: profile coordinates are metres",
                                numbers[k], 1)
    return data[finite]


def _parse_rows(path: Path, lines: list[str], ix: int, iz: int) -> np.ndarray:
    """Slow path: parse row by row, allowing empty/nan cells, naming the first bad line."""
    ncol = max(ix, iz) + 1
    out = []
    for n, raw in enumerate(lines[1:], start=2):
        if not raw.strip():
            continue
        cells = raw.split(",")
        if len(cells) < ncol:
            raise InputFileError.at(path, f"expected at least {ncol} comma-separated values, "
                                          f"got {len(cells)}", n, 1)
        row = []
        for k in (ix, iz):
            c = cells[k].strip()
            if c == "" or c.lower() == "nan":
                row.append(np.nan)
                continue
            try:
                row.append(float(c))
            except ValueError:
                raise InputFileError.at(path, f"not a number: {c!r}", n, 1) from None
        out.append(row)
    return np.array(out, dtype=float).reshape(-1, 2)


def write_profile_csv(path: str | Path, points: np.ndarray) -> None:
    """Write (N, 2) points as ``x,z`` CSV (metres), atomically."""
    P = np.asarray(points, dtype=float).reshape(-1, 2)
    body = "\n".join(f"{x:.9g},{z:.9g}" for x, z in P)
    atomic_write_text(path, "x,z\n" + body + ("\n" if len(P) else ""))


# ------------------------------------------------------------------------------------ YAML


def _missing(ypath: str, container: LocDict, key: str, msg: str) -> Problem:
    """A missing key; pointed at a key spelled almost like it if there is one (a typo)."""
    import difflib

    near = difflib.get_close_matches(key, [str(k) for k in container], n=1, cutoff=0.75)
    if near:
        line, col = container.loc_of(near[0])
        return Problem(ypath, line, col, f"{msg} (is {near[0]!r} a typo for {key}?)")
    return Problem(ypath, container.loc[0], container.loc[1], msg)


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def load_dataset(path: str | Path, *, require_radius: bool = True,
                 phases: Sequence[str] = CALIBRATION_PHASES, min_points: int = 3) -> ProfileDataset:
    """Load and validate a dataset folder (or its ``dataset.yaml``).

    Collects every problem (bad keys, poses, phases, missing or malformed profile files) and raises
    one ``InputFileError`` listing them all with FILE:LINE:COL.
    """
    p = Path(path)
    folder = p.parent if p.is_file() or p.suffix in (".yaml", ".yml") else p
    yaml_path = p if p.suffix in (".yaml", ".yml") else folder / DATASET_FILE
    if not folder.exists():
        raise InputFileError.at(folder, "dataset folder not found")
    if not yaml_path.exists():
        raise InputFileError.at(yaml_path, f"no {DATASET_FILE} in the dataset folder")
    doc = load_yaml(yaml_path)
    ypath = str(yaml_path)
    if not isinstance(doc, LocDict):
        raise InputFileError.at(ypath, "dataset must be a mapping with keys sphere_radius and records",
                                *(getattr(doc, "loc", (None, None))))
    problems: list[Problem] = []
    radius = None
    radius_line = doc.loc_of("sphere_radius")[0] if "sphere_radius" in doc else None
    if "sphere_radius" in doc:
        r = doc["sphere_radius"]
        if not _num(r) or r <= 0:
            problems.append(problem(ypath, doc, "sphere_radius",
                                    f"sphere_radius must be a positive number of metres, got {r!r}"))
        elif r > 0.5:
            problems.append(problem(ypath, doc, "sphere_radius",
                                    f"sphere_radius {r} m is implausible: the unit is metres "
                                    f"(did you mean {r / 1000:g}?)"))
        elif r < 1e-3:
            problems.append(problem(ypath, doc, "sphere_radius",
                                    f"sphere_radius {r} m is below 1 mm: implausible for a "
                                    "calibration sphere"))
        else:
            radius = float(r)
    elif require_radius:
        problems.append(_missing(ypath, doc, "sphere_radius", "missing key sphere_radius (metres)"))
    records_node = doc.get("records")
    records: list[ProfileRecord] = []
    if "records" not in doc:
        problems.append(_missing(ypath, doc, "records", "missing key records (a list)"))
    elif not isinstance(records_node, LocList):
        problems.append(problem(ypath, doc, "records", "records must be a list of "
                                                       "{phase, flange_pose, profile}"))
    else:
        if not records_node:
            problems.append(problem(ypath, doc, "records", "records is empty"))
        for i, rec in enumerate(records_node):
            line = records_node.loc_of(i)[0]
            if not isinstance(rec, LocDict):
                problems.append(problem(ypath, records_node, i,
                                        "record must be a mapping {phase, flange_pose, profile}"))
                continue
            ok = True
            for key in ("phase", "flange_pose", "profile"):
                if key not in rec:
                    problems.append(_missing(ypath, rec, key, f"record {i}: missing key {key}"))
                    ok = False
            phase = rec.get("phase")
            if "phase" in rec and phase not in phases:
                problems.append(problem(ypath, rec, "phase",
                                        f"record {i}: phase must be one of {', '.join(phases)}, "
                                        f"got {phase!r}"))
                ok = False
            pose = rec.get("flange_pose")
            T = None
            if "flange_pose" in rec:
                if (not isinstance(pose, list) or len(pose) != 6
                        or not all(_num(v) for v in pose)):
                    problems.append(problem(ypath, rec, "flange_pose",
                                            f"record {i}: flange_pose must be a UR vector of 6 "
                                            "numbers [x, y, z, rx, ry, rz] (m, rad)"))
                    ok = False
                elif max(abs(v) for v in pose[:3]) > 20:
                    problems.append(problem(ypath, rec, "flange_pose",
                                            f"record {i}: flange position {pose[:3]} looks like "
                                            "millimetres: the unit is metres"))
                    ok = False
                else:
                    T = T_from_ur(pose)
            prof = rec.get("profile")
            pts = None
            ppath = None
            if "profile" in rec:
                if not isinstance(prof, str) or not prof.strip():
                    problems.append(problem(ypath, rec, "profile",
                                            f"record {i}: profile must be a CSV path relative to "
                                            "the dataset folder"))
                    ok = False
                elif Path(prof).is_absolute():
                    problems.append(problem(ypath, rec, "profile",
                                            f"record {i}: profile {prof} is an absolute path: "
                                            "paths are relative to the dataset folder (so the "
                                            "folder can be moved or copied)"))
                    ok = False
                else:
                    ppath = folder / prof
                    if ppath.is_dir():
                        problems.append(problem(ypath, rec, "profile",
                                                f"record {i}: profile {prof} is a folder, not a "
                                                "CSV file"))
                        ok = False
                    elif not ppath.is_file():
                        problems.append(problem(ypath, rec, "profile",
                                                f"record {i}: profile file not found: {ppath}"))
                        ok = False
                    else:
                        try:
                            pts = load_profile_csv(ppath)
                        except InputFileError as e:
                            problems.extend(e.problems)
                            ok = False
                        else:
                            if len(pts) < min_points:
                                problems.append(problem(ypath, rec, "profile",
                                                        f"record {i}: profile {prof} has {len(pts)}"
                                                        f" valid points (need at least {min_points})"))
                                ok = False
            if ok:
                records.append(ProfileRecord(phase=str(phase), T_base_flange=T, points=pts,
                                             index=i, line=line, profile_path=ppath))
    if problems:
        raise InputFileError(problems)
    extra = {k: to_plain(v) for k, v in doc.items() if k not in ("sphere_radius", "records")}
    return ProfileDataset(records=records, sphere_radius=radius, folder=folder,
                          radius_line=radius_line, extra=extra)


def write_dataset(folder: str | Path, records: Iterable[ProfileRecord | tuple[str, np.ndarray, np.ndarray]],
                  sphere_radius: float | None = None, extra: dict[str, Any] | None = None,
                  overwrite: bool = False) -> Path:
    """Write a dataset folder (profiles first, dataset.yaml last and atomically).

    Refuses to replace an existing dataset.yaml unless ``overwrite`` is set, so a recorded
    calibration run is never lost silently. Returns the path of dataset.yaml.
    """
    folder = Path(folder)
    yaml_path = folder / DATASET_FILE
    if yaml_path.exists() and not overwrite:
        raise FileExistsError(f"{yaml_path} exists (pass overwrite=True to replace it)")
    (folder / "profiles").mkdir(parents=True, exist_ok=True)
    out: list[dict[str, Any]] = []
    for i, rec in enumerate(records):
        if isinstance(rec, ProfileRecord):
            phase, T, pts = rec.phase, rec.T_base_flange, rec.points
        else:
            phase, T, pts = rec
        rel = f"profiles/{i:03d}.csv"
        write_profile_csv(folder / rel, pts)
        out.append({"phase": phase, "flange_pose": [round(v, 10) for v in T_to_ur(T)], "profile": rel})
    doc: dict[str, Any] = {}
    if sphere_radius is not None:
        doc["sphere_radius"] = float(sphere_radius)
    for k, v in (extra or {}).items():
        doc[k] = _plain(v)
    doc["records"] = out
    atomic_write_text(yaml_path, dump_yaml(doc))
    return yaml_path


def _plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


# ------------------------------------------------------------------------ synthetic generator


@dataclass
class SynthProfiler:
    """A fan of rays from the sensor origin in its x-z plane (laser triangulation line)."""

    n_points: int = 800
    fov: float = math.radians(30.0)  # full fan angle
    z_min: float = 0.06
    z_max: float = 0.20
    noise: float = 10e-6  # range noise sigma (m)
    stray_fraction: float = 0.005  # random stray returns
    dropout: float = 0.0  # fraction of valid points lost


@dataclass
class SynthScene:
    """Analytic shapes in the robot base frame."""

    spheres: list[tuple[np.ndarray, float]] = field(default_factory=list)  # (centre, radius)
    cylinders: list[tuple[np.ndarray, np.ndarray, float]] = field(default_factory=list)  # (point, axis, r)
    planes: list[tuple[np.ndarray, float]] = field(default_factory=list)  # (unit normal n, d): n.p = d


def synth_profile(scene: SynthScene, T_base_sensor: np.ndarray, prof: SynthProfiler,
                  rng: np.random.Generator) -> np.ndarray:
    """Exact profile of the analytic scene seen from T_base_sensor -> (M, 2) valid x, z points."""
    th = np.linspace(-prof.fov / 2, prof.fov / 2, prof.n_points)
    d_s = np.column_stack([np.sin(th), np.zeros_like(th), np.cos(th)])
    R, o = T_base_sensor[:3, :3], T_base_sensor[:3, 3]
    D = d_s @ R.T
    t = np.full(len(th), np.inf)
    for c, r in scene.spheres:
        oc = o - np.asarray(c)
        b = D @ oc
        disc = b ** 2 - (oc @ oc - r * r)
        with np.errstate(invalid="ignore"):
            t1 = -b - np.sqrt(disc)
        t1 = np.where((disc >= 0) & (t1 > 0), t1, np.inf)
        t = np.minimum(t, t1)
    for p0, a, r in scene.cylinders:
        a = np.asarray(a, dtype=float) / np.linalg.norm(a)
        w = o - np.asarray(p0)
        Dp = D - np.outer(D @ a, a)
        wp = w - (w @ a) * a
        A = (Dp ** 2).sum(axis=1)
        B = 2 * Dp @ wp
        C = wp @ wp - r * r
        disc = B ** 2 - 4 * A * C
        with np.errstate(invalid="ignore", divide="ignore"):
            t1 = (-B - np.sqrt(disc)) / (2 * A)
        t1 = np.where((disc >= 0) & (t1 > 0), t1, np.inf)
        t = np.minimum(t, t1)
    for n, dd in scene.planes:
        n = np.asarray(n, dtype=float)
        den = D @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (dd - o @ n) / den
        t1 = np.where(np.isfinite(t1) & (t1 > 0), t1, np.inf)
        t = np.minimum(t, t1)
    t = t + rng.normal(0.0, prof.noise, len(t))
    x, z = t * d_s[:, 0], t * d_s[:, 2]
    valid = np.isfinite(t) & (z >= prof.z_min) & (z <= prof.z_max)
    if prof.dropout > 0:
        valid &= rng.random(len(t)) >= prof.dropout
    if prof.stray_fraction > 0:
        stray = rng.random(len(t)) < prof.stray_fraction
        zs = rng.uniform(prof.z_min, prof.z_max, len(t))
        x = np.where(stray, zs * np.tan(th), x)
        z = np.where(stray, zs, z)
        valid |= stray
    return np.column_stack([x[valid], z[valid]])


def _perturb(T: np.ndarray, sigma_t: float, sigma_r: float, rng: np.random.Generator) -> np.ndarray:
    if sigma_t <= 0 and sigma_r <= 0:
        return T
    dT = make_T(rotvec_to_matrix(rng.normal(0, sigma_r, 3)), rng.normal(0, sigma_t, 3))
    return T @ dT


def default_T_flange_sensor() -> np.ndarray:
    """A plausible side-mounted profiler: 40 mm off-axis, 75 mm down, tilted 12 deg."""
    R = rotvec_to_matrix([0.05, -0.21, 0.6])
    return make_T(R, [0.042, -0.031, 0.075])


def plan_calibration_poses(
    centre: Sequence[float], radius: float, T_flange_sensor: np.ndarray, *,
    rng: np.random.Generator | int = 0, n_translation: int = 15, n_rotation: int = 15,
    n_free: int = 0, standoff: float = 0.13, R_base_sensor: np.ndarray | None = None,
    max_rotation: float = math.radians(25.0), pivot_error: float = 0.003,
    both_sides: bool = True, x_span: float = 0.010, z_span: float = 0.035,
    pivot_in_flange: np.ndarray | None = None,
) -> list[tuple[str, np.ndarray]]:
    """Flange poses for a calibration, as a good operator would choose them.

    translation: one orientation, the sphere seen at varied (x, +-y, z) in the sensor frame with
    the laser plane 0.3-0.75 R off the centre (away from equator and poles); rotation: rotations
    up to ``max_rotation`` about a pivot near the sphere (the TCP the skill sets before that
    phase, known to ``pivot_error``; or ``pivot_in_flange`` exactly), so the sphere stays in view
    for large angles; free: arbitrary orientations and positions. ``T_flange_sensor`` is what the
    planner believes (nominal mount).
    """
    gen = np.random.default_rng(rng)
    T_fs = np.asarray(T_flange_sensor, dtype=float)
    c = np.asarray(centre, dtype=float)
    R = radius
    R_bs0 = (rotvec_to_matrix([math.pi, 0, 0]) @ rotvec_to_matrix([0.15, -0.1, 0.3])
             if R_base_sensor is None else np.asarray(R_base_sensor, dtype=float))
    R_bf0 = R_bs0 @ T_fs[:3, :3].T

    def sample_S() -> np.ndarray:
        y = gen.uniform(0.3, 0.75) * R * (gen.choice([-1, 1]) if both_sides else 1)
        return np.array([gen.uniform(-x_span, x_span), y, standoff + gen.uniform(-z_span, z_span)])

    def flange_for(R_bf: np.ndarray, S: np.ndarray) -> np.ndarray:
        R_bs = R_bf @ T_fs[:3, :3]
        return make_T(R_bs, c - R_bs @ S) @ invert(T_fs)

    def visible(T_bf: np.ndarray) -> bool:
        T_sb = invert(T_bf @ T_fs)
        S = T_sb[:3, :3] @ c + T_sb[:3, 3]
        return (0.2 * R < abs(S[1]) < 0.85 * R and abs(S[0]) < x_span
                and abs(S[2] - standoff) < z_span)

    poses: list[tuple[str, np.ndarray]] = []
    for _ in range(n_translation):
        poses.append(("translation", flange_for(R_bf0, sample_S())))
    if n_rotation:
        S0 = np.array([0.0, 0.5 * R, standoff])
        T_bf_pivot = flange_for(R_bf0, S0)
        if pivot_in_flange is not None:
            q = np.asarray(pivot_in_flange, dtype=float)
        else:
            q = T_fs[:3, :3] @ S0 + T_fs[:3, 3] + gen.normal(0, pivot_error / math.sqrt(3), 3)
        P = T_bf_pivot[:3, :3] @ q + T_bf_pivot[:3, 3]  # pivot point in base
        got = 0
        for _ in range(20000):
            if got == n_rotation:
                break
            w = gen.normal(size=3)
            w *= gen.uniform(0.3, 1.0) * max_rotation / np.linalg.norm(w)
            R_bf = R_bf0 @ rotvec_to_matrix(w)
            T_bf = make_T(R_bf, P - R_bf @ q)
            if visible(T_bf):
                poses.append(("rotation", T_bf))
                got += 1
    for _ in range(n_free):
        w = gen.normal(size=3)
        w *= gen.uniform(0.2, 1.0) * max_rotation / np.linalg.norm(w)
        poses.append(("free", flange_for(R_bf0 @ rotvec_to_matrix(w), sample_S())))
    return poses


def synth_calibration_dataset(
    *, rng: np.random.Generator | int = 0, n_translation: int = 15, n_rotation: int = 15,
    n_free: int = 0, sphere_radius: float = 0.01905,
    sphere_centre: Sequence[float] = (0.55, -0.05, 0.25),
    T_flange_sensor: np.ndarray | None = None, standoff: float = 0.13,
    profiler: SynthProfiler | None = None, repeatability: float = 15e-6,
    max_rotation: float = math.radians(25.0), pivot_error: float = 0.003, table: bool = True,
    both_sides: bool = True, x_span: float = 0.010, z_span: float = 0.035,
    pivot_in_flange: np.ndarray | None = None,
) -> tuple[list[ProfileRecord], dict[str, Any]]:
    """Records as an operator would teach them (``plan_calibration_poses``), plus the truth.

    Recorded poses are what the controller reports; the profile is taken from that pose
    perturbed by the robot's repeatability (``repeatability`` m per axis, 1 sigma; orientation
    repeatability / 0.3 m rad per axis): the worst case, in which the reported pose does not
    follow the physical error. ``pivot_in_flange=(0, 0, 0)`` rotates about the flange with its
    position locked (the paper's protocol: small rotations before the sphere leaves the line).
    """
    gen = np.random.default_rng(rng)
    prof = profiler or SynthProfiler()
    T_fs = default_T_flange_sensor() if T_flange_sensor is None else np.asarray(T_flange_sensor)
    c = np.asarray(sphere_centre, dtype=float)
    R = sphere_radius
    scene = SynthScene(spheres=[(c, R)])
    if table:  # the table under the sphere's stem
        scene.planes.append((np.array([0.0, 0.0, 1.0]), c[2] - R - 0.04))
    sig_r = repeatability / 0.3
    poses = plan_calibration_poses(c, R, T_fs, rng=gen, n_translation=n_translation,
                                   n_rotation=n_rotation, n_free=n_free, standoff=standoff,
                                   max_rotation=max_rotation, pivot_error=pivot_error,
                                   both_sides=both_sides, x_span=x_span, z_span=z_span,
                                   pivot_in_flange=pivot_in_flange)
    records = []
    for i, (phase, T_bf) in enumerate(poses):
        T_true = _perturb(T_bf, repeatability, sig_r, gen)
        pts = synth_profile(scene, T_true @ T_fs, prof, gen)
        records.append(ProfileRecord(phase=phase, T_base_flange=T_bf, points=pts, index=i))
    truth = {"T_flange_sensor": T_fs, "sphere_centre_base": c, "sphere_radius": R}
    return records, truth


def synth_scan_records(scene: SynthScene, T_flange_sensor: np.ndarray,
                       sensor_poses: Sequence[np.ndarray], *, rng: np.random.Generator | int = 0,
                       profiler: SynthProfiler | None = None, repeatability: float = 15e-6,
                       T_flange_sensor_true: np.ndarray | None = None) -> list[ProfileRecord]:
    """``scan`` records for metrology: the robot is commanded to the given sensor poses using the
    calibrated ``T_flange_sensor``; the physical sensor sits at the true one."""
    gen = np.random.default_rng(rng)
    prof = profiler or SynthProfiler()
    T_true_fs = T_flange_sensor if T_flange_sensor_true is None else T_flange_sensor_true
    out = []
    for i, T_bs in enumerate(sensor_poses):
        T_bf = T_bs @ invert(T_flange_sensor)
        T_phys = _perturb(T_bf, repeatability, repeatability / 0.3, gen)
        pts = synth_profile(scene, T_phys @ T_true_fs, prof, gen)
        out.append(ProfileRecord(phase="scan", T_base_flange=T_bf, points=pts, index=i))
    return out
