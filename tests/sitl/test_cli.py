"""``python -m sitl up`` / ``down`` as a person (or a test) runs them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from sitl.launch import process_start_ticks
from tests.sitl._helpers import free_port_block

CWD = Path(__file__).resolve().parents[2]


def sitl(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sitl", *args], cwd=CWD, capture_output=True, text=True,
        timeout=60, env={**os.environ, "PX4_DIR": ""},
    )  # fmt: skip


def processes_with(marker: str) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if marker in cmdline:
                found.append(int(entry.name))
    return found


def test_up_three_then_down_leaves_nothing_behind(tmp_path: Path) -> None:
    local, remote = free_port_block(3), free_port_block(3)
    truth = tmp_path / "truth.jsonl"
    up = sitl(
        "up", "--drones", "3", "--run-dir", str(tmp_path), "--ready-delay", "0.5",
        "--local-port-base", str(local), "--remote-port-base", str(remote),
        "--truth", str(truth),
    )  # fmt: skip
    assert up.returncode == 0, up.stderr
    assert f"drone 3: udpin://0.0.0.0:{remote + 2}" in up.stdout
    state = json.loads((tmp_path / "sitl-state.json").read_text())
    pids = [p["pid"] for p in state["processes"]]
    assert all(process_start_ticks(pid) is not None for pid in pids)
    marker = f"--local-port-base {local} "
    assert processes_with(marker) == pids
    first = json.loads(truth.read_text().splitlines()[0])
    assert [v["sys_id"] for v in first["vehicles"]] == [1, 2, 3]

    status = sitl("status", "--run-dir", str(tmp_path))
    assert status.returncode == 0
    assert f"simulator (pid {pids[0]}): running" in status.stdout

    down = sitl("down", "--run-dir", str(tmp_path))
    assert down.returncode == 0, down.stderr
    assert "stopped simulator" in down.stdout
    assert processes_with(marker) == []
    assert not (tmp_path / "sitl-state.json").exists()
    assert sitl("down", "--run-dir", str(tmp_path)).stdout.strip() == "nothing to stop"
    assert sitl("status", "--run-dir", str(tmp_path)).returncode == 1


def test_up_refuses_bad_input_clearly(tmp_path: Path) -> None:
    bad = sitl("up", "--drones", "2", "--starts", "47.3,8.5,488", "--run-dir", str(tmp_path))
    assert bad.returncode == 2
    assert "1 start positions given for 2 drones" in bad.stderr
    bad = sitl("up", "--drones", "1", "--starts", "95,8.5,488", "--run-dir", str(tmp_path))
    assert bad.returncode == 2 and "latitude 95.0 is not in [-90, 90]" in bad.stderr
    bad = sitl(
        "up", "--drones", "1", "--px4-dir", str(tmp_path / "no-build"), "--run-dir", str(tmp_path)
    )
    assert bad.returncode == 2 and "does not exist" in bad.stderr
    bad = sitl("sim", "--param", "COM_OF_LOSS_T=99", "--duration", "1")
    assert bad.returncode == 2 and "COM_OF_LOSS_T = 99 is outside its range [0, 60]" in bad.stderr
    bad = sitl("sim", "--param", "NO_SUCH=1", "--duration", "1")
    assert bad.returncode == 2 and "no parameter 'NO_SUCH'" in bad.stderr
