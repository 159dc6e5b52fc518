"""``flight demo`` end to end: its own broker, built-in vehicles, one runner per drone, and a
report computed from the vehicles' ground truth."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.flight_sitl._harness import REPO
from tests.sitl._helpers import free_port_block

pytestmark = pytest.mark.slow


def test_demo_flies_the_paper_scenario_and_writes_a_ground_truth_report(
    tmp_path: Path, backend: str
) -> None:
    out = tmp_path / "demo"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    argv = [sys.executable, "-m", "flight.cli", "demo", "--drones", "3", "--seed", "1",
            "--out", str(out), "--max-time", "120"]  # fmt: skip
    if backend == "px4":
        argv += ["--px4-dir", env["PX4_DIR"]]
    else:
        env.pop("PX4_DIR", None)
        argv += ["--ready-delay", "1", "--remote-port-base", str(free_port_block(3)),
                 "--local-port-base", str(free_port_block(3))]  # fmt: skip
    proc = subprocess.run(argv, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "overlap frames" in proc.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["drones"] == 3
    assert metrics["overlap_frames"] == 0
    assert metrics["arrived_fraction"] == 1.0
    assert metrics["backend"] == backend
    assert set(metrics["exit_codes"].values()) == {0}
    for figure in ("trajectories.png", "camera_image.png", "added_distance.png", "wait_time.png"):
        assert (out / figure).stat().st_size > 1000, figure
    # The ground truth behind it covers the whole flight of all three vehicles.
    lines = (out / "truth.jsonl").read_text().splitlines()
    assert len(lines) > 100 and len(json.loads(lines[-1])["vehicles"]) == 3
    # Everything it started is stopped: the vehicles' state file is gone.
    assert "sitl-state.json" not in {p.name for p in (out / "sitl").glob("*")}
    assert not (out / "sitl" / "sitl-state.json").exists()
