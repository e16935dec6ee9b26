"""Acceptance: a teach session driven through a pseudo-terminal (pexpect) records a taught
instance with the terminal jog keys; a task then executes it on the sim cell."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pexpect
import yaml

from aimm.taught import TaughtStore

ROOT = Path(__file__).resolve().parents[1]


def mini_cell(tmp: Path) -> Path:
    d = yaml.safe_load((ROOT / "cells" / "sim.yaml").read_text())
    d["devices"] = {k: v for k, v in d["devices"].items()
                    if v["kind"] in ("arm", "gripper", "platform")}
    p = tmp / "mini_cell.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return p


def read_pose(child: pexpect.spawn) -> np.ndarray:
    child.expect(r"pose ((?:[-+]\d+\.\d+ ?){6})")
    return np.array([float(v) for v in child.match.group(1).split()])


def test_teach_by_jog_keys_in_a_pty_then_run(tmp_path: Path, capsys) -> None:
    cell = mini_cell(tmp_path)
    taught = tmp_path / "taught"
    child = pexpect.spawn(sys.executable, ["-m", "aimm", "teach", "move_to", "--as", "jogged",
                                           "--cell", str(cell), "--taught", str(taught)],
                          encoding="utf-8", timeout=30, dimensions=(40, 120))
    try:
        child.expect("Guide the arm")
        start = read_pose(child)
        for key in "fff":  # 3 x 1 cm down
            child.send(key)
            last = read_pose(child)
        child.send("+")  # step 2 cm
        read_pose(child)
        child.send("w")  # +2 cm in x
        last = read_pose(child)
        child.send("j")  # locked? no: all axes free while teaching move_to
        last = read_pose(child)
        child.send("\r")
        child.expect("confirmed")
        child.expect(r"saved .*jogged\.yaml \(version 1\)")
        child.expect(pexpect.EOF)
    finally:
        child.close()
    assert child.exitstatus == 0
    assert np.allclose(last[:3] - start[:3], [0.02, 0.0, -0.03], atol=2e-4)
    rec = TaughtStore(taught).load("jogged")
    assert rec.skill == "move_to" and rec.cell == "sim-demo" and rec.frame == "base"
    assert np.allclose(rec.params["pose"][:3], last[:3], atol=1e-4)

    # teaching again under the same name is refused before the arm is freed
    from aimm.cli import main

    assert main(["teach", "move_to", "--as", "jogged", "--cell", str(cell), "--taught",
                 str(taught)]) == 1
    out = capsys.readouterr()
    assert "--overwrite" in out.err and "Guide" not in out.out

    task = tmp_path / "go.yaml"
    task.write_text("taught: taught\nsteps:\n  - {skill: move_to, use: jogged, "
                    "with: {motion: linear}}\n")
    assert main(["run", str(task), "--cell", str(cell), "--json", "--log-dir",
                 str(tmp_path / "runs")]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["status"] == "completed" and d["steps"][0]["ok"] == 1


def test_ctrl_c_at_an_operator_prompt_stops_and_resume_continues(tmp_path: Path) -> None:
    """A real process on a pty: Ctrl-C while the task waits for the operator stops it safely;
    `aimm run --resume` asks again (the interrupted step) and finishes without redoing step 1."""
    cell = mini_cell(tmp_path)
    (tmp_path / "taught").mkdir()
    (tmp_path / "taught" / "home.yaml").write_text(
        "skill: move_to\nschema_version: 1\nparams:\n  pose: [0.3, -0.1, 0.3, 3.14159, 0, 0]\n")
    task = tmp_path / "ask.yaml"
    task.write_text("task: ask\ntaught: taught\nsteps:\n  - {skill: move_to, use: home}\n"
                    "  - {id: ask, skill: operator_confirm, with: {prompt: \"Parts loaded?\"}}\n"
                    "  - {id: again, skill: move_to, use: home, with: {motion: linear}}\n")
    base = ["-m", "aimm", "run", str(task), "--cell", str(cell), "--log-dir",
            str(tmp_path / "runs")]
    child = pexpect.spawn(sys.executable, base, encoding="utf-8", timeout=30)
    child.expect(r"Parts loaded\? \[y/n\]")
    child.sendintr()
    child.expect("stopping safely")
    child.expect(r"stopped safely at step 'ask'; resume with")
    child.expect(pexpect.EOF)
    child.close()
    assert child.exitstatus == 130
    child = pexpect.spawn(sys.executable, base + ["--resume"], encoding="utf-8", timeout=30)
    child.expect("resuming 'ask' at step 'ask'")
    child.expect(r"Parts loaded\? \[y/n\]")
    child.sendline("y")
    child.expect("ask: completed")
    child.expect(pexpect.EOF)
    child.close()
    assert child.exitstatus == 0
    log = sorted((tmp_path / "runs").glob("ask-*.run.jsonl"))[-1]
    started = [json.loads(x)["id"] for x in log.read_text().splitlines()
               if json.loads(x)["event"] == "step_start"]
    assert started == ["ask", "again"]  # step 1 not repeated
