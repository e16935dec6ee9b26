"""The station demo end to end on the sim cell, judged by sim truth.

The reference vision server runs as a separate process (started by the task's vision_connect
step) and is reached over loopback TCP; the platform docks with a random docking error.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from aimm.taught import TaughtStore
from primitives.cell import load_cell
from skills import vision_pick as vp
from skills.context import SkillContext
from tasks.loader import load_task
from tasks.runner import Runner

TASK = Path(__file__).resolve().parents[1] / "tasks" / "examples" / "station_demo.yaml"


@pytest.mark.parametrize("seed", [7])
def test_station_demo_by_sim_truth(tmp_path, seed):
    task = load_task(TASK)
    cell = load_cell(seed=seed)
    try:
        ctx = SkillContext(cell, taught=TaughtStore(task.taught_dir))
        ctx.prepare()
        summary = Runner(task, ctx, log_dir=tmp_path, out=io.StringIO(), quiet=True).run()
        assert summary.status == "completed", summary.to_dict()
        w = cell.world
        # docked with an error, yet the switch was hit within 3 mm of its axis (sim truth)
        err = cell.platform.last_docking_error
        assert np.hypot(err[0], err[1]) > 1e-4
        presses = w.presses("button_a")
        assert len(presses) == 1 and presses[0].offset <= 0.003, presses
        # two caps in the tray (true positions), the QC passed
        tray = w.T_base_obj("tray")[:3, 3]
        in_tray = [o.name for o in w.scene.with_tag("rotor_cap")
                   if np.all(np.abs(w.T_base_obj(o.name)[:2, 3] - tray[:2]) < [0.09, 0.05])]
        assert len(in_tray) == 2
        log = next(tmp_path.glob("station_demo-*.run.jsonl"))
        events = [json.loads(line) for line in log.read_text().splitlines()]
        kinds = {e["event"] for e in events}
        assert {"qr_calibrated", "vision_pick", "qc", "vision_connected"} <= kinds
        qc = [e for e in events if e["event"] == "qc"][-1]
        assert qc["status"] == "pass"
        started = [e for e in events if e["event"] == "vision_connected"][0]["started"]
        assert started and started["pid"] > 0  # a separate server process
    finally:
        cell.close()
        vp._stop_started()


def test_vision_connect_replaces_a_server_without_the_jobs(tmp_path):
    """Something else answers on the configured port without our jobs: start our own server."""
    from skills.vision_pick import VisionConnect, VisionConnectParams
    from vision_protocol.server import VisionServer

    other = VisionServer(None, port=0).start()  # C's example job file: no rotor_caps_sim
    cell = load_cell(seed=3)
    cell.services["vision"] = {"host": "127.0.0.1", "port": other.port, "timeout": 5.0}
    try:
        ctx = SkillContext(cell)
        with pytest.raises(Exception) as e:
            VisionConnect().run(ctx, VisionConnectParams(jobs=["rotor_caps_sim"]))
        assert getattr(e.value, "code", "") == "vision.missing_job"
        r = VisionConnect().run(ctx, VisionConnectParams(jobs=["rotor_caps_sim"], port=0,
                                                         start_reference_server="station_jobs.yaml"))
        assert r.outputs["started"]["port"] != other.port
        assert cell.services["vision"]["port"] == r.outputs["started"]["port"]
        assert "rotor_caps_sim" in str(ctx.vision().jobs())
        ctx.close()
    finally:
        cell.close()
        other.stop()
        vp._stop_started()
