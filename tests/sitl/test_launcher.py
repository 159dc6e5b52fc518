"""The launcher: PX4 instances (a fake bin/px4 where no PX4 build exists), the state file, and
never signalling a process it did not start."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from sitl import Geodetic, launch
from sitl._px4 import NO_PX4_REASON, Px4NotFound, find_build, instance_env
from sitl.launch import LaunchError, ProcessRecord, RunState, process_start_ticks
from tests.sitl._helpers import free_port_block

FAKE_PX4 = textwrap.dedent(
    """\
    #!{python}
    # Behaves like PX4 for the launcher: records how it was started, then runs the built-in
    # simulator as instance k (same PID), or misbehaves as FAKE_PX4_MODE asks.
    import json, os, signal, sys, time
    args = sys.argv[1:]
    k = int(args[args.index("-i") + 1])
    with open("fake_px4.json", "w") as f:
        json.dump({{"argv": sys.argv, "cwd": os.getcwd(),
                   "env": {{n: v for n, v in os.environ.items() if n.startswith("PX4_")}},
                   "saved_params_at_start": os.path.exists("parameters.bson")}}, f)
    with open("parameters.bson", "w") as f:
        f.write("PX4 saves its parameters here")
    mode = os.environ.get("FAKE_PX4_MODE", "sim")
    if mode == "exit":
        sys.exit(3)
    if mode == "ignore-term":
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        while True:
            time.sleep(1)
    start = ",".join(os.environ[f"PX4_HOME_{{a}}"] for a in ("LAT", "LON", "ALT"))
    os.execv(sys.executable, [sys.executable, "-m", "sitl", "sim", "--drones", "1",
             "--first-instance", str(k), "--starts", start, "--ready-delay", "0.3",
             "--local-port-base", os.environ["FAKE_LOCAL_BASE"],
             "--remote-port-base", os.environ["FAKE_REMOTE_BASE"]])
    """
)

STARTS = [Geodetic(47.3977, 8.5456, 488.0), Geodetic(47.3978, 8.5457, 490.5)]


@pytest.fixture
def fake_build(tmp_path: Path) -> Path:
    build = tmp_path / "px4_sitl_default"
    (build / "bin").mkdir(parents=True)
    (build / "etc").mkdir()
    px4 = build / "bin" / "px4"
    px4.write_text(FAKE_PX4.format(python=sys.executable))
    px4.chmod(0o755)
    return build


def fake_env(mode: str = "sim", count: int = 2) -> tuple[dict[str, str], int]:
    local, remote = free_port_block(count), free_port_block(count)
    env = {"FAKE_PX4_MODE": mode, "FAKE_LOCAL_BASE": str(local), "FAKE_REMOTE_BASE": str(remote)}
    return env, remote


def test_no_px4_build_is_refused_with_a_clear_message(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("PX4_DIR", raising=False)
    with pytest.raises(Px4NotFound, match="set PX4_DIR to a PX4 v1.16 build folder"):
        find_build(None)
    with pytest.raises(Px4NotFound, match="bin/px4 is missing"):
        find_build(tmp_path)
    with pytest.raises(Px4NotFound, match="does not exist"):
        launch.up_px4(1, px4_dir=tmp_path / "nowhere", run_dir=tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_instance_environment() -> None:
    env = instance_env(3, STARTS[1], speed=4.0, params={"COM_OF_LOSS_T": 2.0}, base={})
    assert env == {
        "PX4_SIM_MODEL": "sihsim_quadx",
        "PX4_HOME_LAT": "47.397800000",
        "PX4_HOME_LON": "8.545700000",
        "PX4_HOME_ALT": "490.500",
        "PX4_PARAM_SDLOG_MODE": "-1",
        "PX4_SIM_SPEED_FACTOR": "4",
        "PX4_PARAM_COM_OF_LOSS_T": "2",
    }
    with pytest.raises(ValueError, match="not a PX4 parameter name"):
        instance_env(0, STARTS[0], params={"com; rm": 1}, base={})


def test_px4_instances_start_ready_and_stop(fake_build: Path, tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    env, remote = fake_env()
    # A stale parameter file from an earlier launch would override this launch's home.
    (fake_build / "rootfs" / "0").mkdir(parents=True)
    (fake_build / "rootfs" / "0" / "parameters.bson").write_text("old home")
    state, warnings = launch.up_px4(
        2, px4_dir=fake_build, starts=STARTS, run_dir=run_dir, extra_env=env,
        remote_port_base=remote, ready_timeout_s=30.0,
    )  # fmt: skip
    try:
        assert warnings == []
        assert [p.role for p in state.processes] == ["PX4 instance 0", "PX4 instance 1"]
        on_disk = launch.read_state(run_dir)
        assert on_disk is not None and [p.pid for p in on_disk.processes] == [
            p.pid for p in state.processes
        ]
        for k, start in enumerate(STARTS):
            seen = json.loads((fake_build / "rootfs" / str(k) / "fake_px4.json").read_text())
            assert seen["argv"] == [
                str(fake_build / "bin" / "px4"),
                "-i",
                str(k),
                "-d",
                str(fake_build / "etc"),
            ]
            assert seen["cwd"] == str(fake_build / "rootfs" / str(k))
            assert seen["saved_params_at_start"] is False
            assert seen["env"]["PX4_SIM_MODEL"] == "sihsim_quadx"
            assert float(seen["env"]["PX4_HOME_LAT"]) == pytest.approx(start.lat_deg)
            assert float(seen["env"]["PX4_HOME_LON"]) == pytest.approx(start.lon_deg)
            assert float(seen["env"]["PX4_HOME_ALT"]) == pytest.approx(start.alt_amsl_m)
            assert seen["env"]["PX4_PARAM_SDLOG_MODE"] == "-1"
        assert [e.remote_port for e in state.endpoints] == [remote, remote + 1]
        assert [e.url for e in state.endpoints] == [
            f"udpin://0.0.0.0:{remote}",
            f"udpin://0.0.0.0:{remote + 1}",
        ]
        with pytest.raises(LaunchError, match="already running"):
            launch.up_px4(1, px4_dir=fake_build, run_dir=run_dir, extra_env=env)
    finally:
        report = launch.down(run_dir)
    assert len(report.stopped) == 2 and not report.killed
    assert all(process_start_ticks(p.pid) is None for p in state.processes)
    assert launch.read_state(run_dir) is None


def test_instance_that_dies_at_start_fails_the_launch(fake_build: Path, tmp_path: Path) -> None:
    env, remote = fake_env("exit", 1)
    with pytest.raises(LaunchError, match="PX4 instance 0"):
        launch.up_px4(
            1,
            px4_dir=fake_build,
            run_dir=tmp_path / "run",
            extra_env=env,
            remote_port_base=remote,
            ready_timeout_s=10.0,
        )
    assert launch.read_state(tmp_path / "run") is None


def _write_state(run_dir: Path, records: list[ProcessRecord]) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / launch.STATE_FILE).write_text(RunState("px4", len(records), records, []).to_json())


def test_down_never_signals_a_process_it_did_not_start(tmp_path: Path) -> None:
    stranger = subprocess.Popen(["sleep", "60"])
    try:
        ticks = process_start_ticks(stranger.pid)
        assert ticks is not None
        # Same PID, other start time: the PID was reused by someone else's process.
        reused = ProcessRecord(stranger.pid, ticks - 1, "PX4 instance 0", ["px4"])
        gone = ProcessRecord(2**22 + 17, 1, "PX4 instance 1", ["px4"])
        _write_state(tmp_path, [reused, gone])
        report = launch.down(tmp_path, grace_s=0.5)
        assert report.not_ours == [f"PX4 instance 0 (pid {stranger.pid})"]
        assert report.already_gone == [f"PX4 instance 1 (pid {2**22 + 17})"]
        assert report.stopped == [] and report.killed == []
        time.sleep(0.2)
        assert stranger.poll() is None  # still running, untouched
    finally:
        stranger.kill()
        stranger.wait()


def test_down_kills_what_ignores_sigterm_after_the_grace(tmp_path: Path) -> None:
    code = (
        "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN);"
        " print('up', flush=True); time.sleep(60)"
    )
    rec = launch._spawn(
        [sys.executable, "-c", code], cwd=tmp_path, env=dict(os.environ),
        log=tmp_path / "stubborn.log", role="stubborn",
    )  # fmt: skip
    for _ in range(100):  # let it install its handler
        if (tmp_path / "stubborn.log").read_text().strip() == "up":
            break
        time.sleep(0.05)
    _write_state(tmp_path, [rec])
    report = launch.down(tmp_path, grace_s=0.5)
    assert report.killed == [f"stubborn (pid {rec.pid})"]
    assert process_start_ticks(rec.pid) is None


@pytest.mark.px4
async def test_real_px4_sitl_up_fly_and_down(tmp_path: Path) -> None:
    import asyncio

    from flight.vehicle import MavsdkVehicle

    try:
        find_build(None)
    except Px4NotFound:
        pytest.skip(NO_PX4_REASON)
    state, _ = await asyncio.to_thread(
        launch.up_px4, 2, starts=STARTS, run_dir=tmp_path, ready_timeout_s=120.0
    )
    try:
        for ep, start in zip(state.endpoints, STARTS, strict=True):
            link = MavsdkVehicle(ep.url, system_id=ep.sys_id)
            try:
                await link.connect(timeout_s=20.0)
                home = await link.wait_ready(timeout_s=60.0)
                assert home.lat_deg == pytest.approx(start.lat_deg, abs=1e-5)
                assert home.lon_deg == pytest.approx(start.lon_deg, abs=1e-5)
                await link.arm()
                await link.takeoff(2.5, timeout_s=60.0)
                await link.start_offboard()
                await link.hold()
                await link.land()
                await link.wait_landed(timeout_s=60.0)
            finally:
                await link.close()
    finally:
        report = await asyncio.to_thread(launch.down, tmp_path)
    assert len(report.stopped) + len(report.killed) == 2
    assert all(process_start_ticks(p.pid) is None for p in state.processes)
