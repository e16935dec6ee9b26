"""Metrology with a calibrated profiler TCP: the paper's validation (Tables 1 and 2) on exact
synthetic scans (not the sim's ray caster), and `aimm measure` on dataset folders."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from aimm.calibration.metrology import (
    cylinder_orbit, format_sphere_table, load_tcp, measure_cylinder, measure_sphere, sphere_sweep,
)
from aimm.calibration.sensor_tcp import calibrate_joint
from aimm.calibration.sensor_tcp_dataset import (
    ProfileDataset, SynthScene, synth_calibration_dataset, synth_scan_records, write_dataset,
)
from aimm.cli import main
from aimm.geometry.transforms import T_to_ur, rotvec_to_matrix

R_SPHERE = 0.01905
D_TUBE = 0.0603


@pytest.fixture(scope="module")
def tcp():
    """A TCP calibrated (joint) from 30 profiles with 10 um noise and 15 um repeatability."""
    recs, truth = synth_calibration_dataset(rng=31)
    j = calibrate_joint(ProfileDataset(records=recs, sphere_radius=truth["sphere_radius"]))
    return j.T_flange_sensor, truth["T_flange_sensor"]


def _sphere_scans(tcp, seed=0):
    T_cal, T_true = tcp
    c = np.array([0.42, 0.18, 0.11])
    scene = SynthScene(spheres=[(c, R_SPHERE)], planes=[(np.array([0, 0, 1.0]), c[2] - R_SPHERE - 0.04)])
    configs = [rotvec_to_matrix([math.pi, 0, 0]),
               rotvec_to_matrix([math.pi, 0, 0]) @ rotvec_to_matrix([0.35, -0.3, 1.7])]
    scans = [synth_scan_records(scene, T_cal, sphere_sweep(c, R_SPHERE, Rb, 0.13, n=30),
                                rng=seed + k, T_flange_sensor_true=T_true)
             for k, Rb in enumerate(configs)]
    return c, scans


def _tube_scan(tcp):
    T_cal, T_true = tcp
    p0, ax = np.array([0.5, -0.1, 0.05]), np.array([0.3, 1.0, 0.0])
    scene = SynthScene(cylinders=[(p0, ax, D_TUBE / 2)], planes=[(np.array([0, 0, 1.0]), p0[2] - D_TUBE / 2)])
    recs = synth_scan_records(scene, T_cal, cylinder_orbit(p0, ax, D_TUBE / 2, 0.13), rng=9,
                              T_flange_sensor_true=T_true)
    return p0, ax / np.linalg.norm(ax), recs


def test_table1_same_sphere_from_two_configurations(tcp):
    c, scans = _sphere_scans(tcp)
    m1, m2 = (measure_sphere(s, tcp[0]) for s in scans)
    assert np.linalg.norm(m1.centre - m2.centre) <= 0.07e-3
    for m in (m1, m2):
        assert abs(m.radius - R_SPHERE) <= 0.03e-3
        assert np.linalg.norm(m.centre - c) < 0.1e-3
        assert m.inliers < m.points  # the table was in view and rejected
    table = format_sphere_table(m1, m2, R_SPHERE)
    assert "Sphere 1 [mm]" in table and "delta [mm]" in table and "19.05" in table


def test_table2_tube_diameter(tcp):
    p0, ax, recs = _tube_scan(tcp)
    m = measure_cylinder(recs, tcp[0], nominal_diameter=D_TUBE)
    assert abs(m.diameter - D_TUBE) <= 0.05e-3
    assert abs(abs(m.axis @ ax) - 1) < 1e-5
    w = m.point - p0
    assert np.linalg.norm(w - (w @ ax) * ax) < 0.1e-3


def test_wrong_tcp_shows_in_the_measurement(tcp):
    """A TCP 1 deg off makes the two configurations disagree: the validation has teeth."""
    T_bad = tcp[0].copy()
    T_bad[:3, :3] = T_bad[:3, :3] @ rotvec_to_matrix([0.0, math.radians(1.0), 0.0])
    _, scans = _sphere_scans((T_bad, tcp[1]))
    m1, m2 = (measure_sphere(s, T_bad) for s in scans)
    assert np.linalg.norm(m1.centre - m2.centre) > 0.5e-3


def test_cli_measure_sphere_pair_and_cylinder(tcp, tmp_path, capsys):
    _, scans = _sphere_scans(tcp, seed=40)
    for k, s in enumerate(scans):
        write_dataset(tmp_path / f"s{k}", s, extra={"nominal_radius": R_SPHERE})
    tcp_file = tmp_path / "tcp.json"
    tcp_file.write_text(json.dumps({"T_flange_sensor": tcp[0].tolist()}))
    assert np.allclose(load_tcp(tcp_file), tcp[0])
    rc = main(["measure", "sphere", str(tmp_path / "s0"), str(tmp_path / "s1"), "--tcp",
               str(tcp_file), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and len(out["measurements"]) == 2
    assert out["comparison"]["centre_difference_m"] <= 0.07e-3
    assert abs(out["measurements"][0]["radius_error_m"]) <= 0.03e-3
    assert main(["measure", "sphere", str(tmp_path / "s0"), str(tmp_path / "s1"), "--tcp",
                 str(tcp_file)]) == 0
    assert "Sphere 2 [mm]" in capsys.readouterr().out

    _, _, recs = _tube_scan(tcp)
    # TCP inside the dataset this time, as a UR vector
    write_dataset(tmp_path / "tube", recs, extra={"T_flange_sensor": T_to_ur(tcp[0]),
                                                  "nominal_diameter": D_TUBE})
    assert main(["measure", "cylinder", str(tmp_path / "tube"), "--json"]) == 0
    cyl = json.loads(capsys.readouterr().out)["measurements"][0]
    assert abs(cyl["diameter_error_m"]) <= 0.05e-3


def test_cli_measure_without_tcp_fails_clearly(tcp, tmp_path, capsys):
    _, scans = _sphere_scans(tcp)
    write_dataset(tmp_path / "s", scans[0][:5])
    assert main(["measure", "sphere", str(tmp_path / "s")]) == 1
    assert "no T_flange_sensor" in capsys.readouterr().err
