"""``flight sitl-up --scenario FILE``: vehicles spawn on the ground below the drones' starts.

The command is flight's (the scenario is), launching through ``python -m sitl up``'s options."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from flight.frames import CameraFrame
from flight.scenario import load_scenario
from tests.sitl._helpers import free_port_block
from tests.sitl.test_cli import CWD, sitl

SCENARIO = """
[camera.geodetic]
lat_deg = 35.6833
lon_deg = 139.4833
alt_amsl_m = 60.0
heading_deg = 90.0

[[drones]]
id = 1
start = [-2.0, 8.0, 3.0]
destination = [2.0, 9.0, 4.0]

[[drones]]
id = 2
start = [2.0, 10.0, 4.0]
destination = [-2.0, 8.0, 3.0]
"""


def sitl_up(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "flight.cli", "sitl-up", *args], cwd=CWD, capture_output=True,
        text=True, timeout=60, env={**os.environ, "PX4_DIR": ""},
    )  # fmt: skip


def test_vehicles_spawn_below_the_scenario_drones(tmp_path: Path) -> None:
    path = tmp_path / "two.toml"
    path.write_text(SCENARIO)
    local, remote = free_port_block(2), free_port_block(2)
    truth = tmp_path / "truth.jsonl"
    up = sitl_up(
        "--scenario", str(path), "--run-dir", str(tmp_path), "--ready-delay", "0.5",
        "--local-port-base", str(local), "--remote-port-base", str(remote), "--truth", str(truth),
        "--no-noise",
    )  # fmt: skip
    try:
        assert up.returncode == 0, up.stderr
        assert f"drone 2: udpin://0.0.0.0:{remote + 1}" in up.stdout
        first = json.loads(truth.read_text().splitlines()[0])
    finally:
        assert sitl("down", "--run-dir", str(tmp_path)).returncode == 0
    scenario = load_scenario(path)
    frame = CameraFrame(scenario.geodetic)
    ground = scenario.geodetic.alt_amsl_m - scenario.camera.pose.height_m
    for spec, vehicle in zip(scenario.drones, first["vehicles"], strict=True):
        lat, lon, alt = frame.ground_below(spec.start, ground)
        got = [vehicle[k] for k in ("lat", "lon", "alt")]
        assert np.allclose(got[:2], [lat, lon], atol=1e-7), (got, lat, lon)
        assert abs(got[2] - alt) < 0.5


def test_scenario_and_drone_count_must_agree(tmp_path: Path) -> None:
    path = tmp_path / "two.toml"
    path.write_text(SCENARIO)
    bad = sitl_up("--scenario", str(path), "--drones", "3", "--run-dir", str(tmp_path))
    assert bad.returncode == 2 and "contradicts the scenario's 2 drones" in bad.stderr
    bad = sitl_up("--scenario", str(path), "--starts", "35.7,139.5,0", "--run-dir", str(tmp_path))
    assert bad.returncode == 2 and "--starts contradicts --scenario" in bad.stderr
    bad = sitl("up", "--run-dir", str(tmp_path))
    assert bad.returncode == 2 and "--drones" in bad.stderr and "flight sitl-up" in bad.stderr
