"""Every script in examples/ runs as a user would run it, so that none of them rots."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from led_tx._simavr import SimulatedUno
from tests.edge.conftest import film_two_drones

REPO = Path(__file__).resolve().parents[2]
EXAMPLES = REPO / "examples"


def run(script: str, *args: str, timeout_s: float = 300.0) -> str:
    """The example's output; a failure shows its stderr."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])]))
    done = subprocess.run(
        [sys.executable, str(EXAMPLES / script), *args], cwd=REPO, env=env,
        capture_output=True, text=True, timeout=timeout_s,
    )  # fmt: skip
    assert done.returncode == 0, f"{script} failed:\n{done.stderr}"
    return done.stdout


def test_every_example_is_run_by_a_test() -> None:
    tested = {"fly_one_drone_on_the_virtual_vehicle.py", "read_a_video_with_the_receiver.py",
              "stream_a_file_to_the_leds.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


def test_fly_one_drone_on_the_virtual_vehicle() -> None:
    out = run("fly_one_drone_on_the_virtual_vehicle.py", "--speed", "5")
    lines = out.splitlines()
    assert lines[0].startswith("ready at 47.397742, 8.545594")
    assert float(lines[1].split()[2]) >= 2.7  # "took off: X m up", within 0.3 m of 3 m
    assert float(lines[2].split()[2]) > 0.5  # "flew east: X m"
    assert lines[-1] == "landed"


def test_read_a_video_with_the_receiver(tmp_path: Path) -> None:
    path = tmp_path / "drones.avi"
    sent = film_two_drones(path)  # two drones sending pilot OOK messages, filmed at 60 fps
    out = run("read_a_video_with_the_receiver.py", str(path), "--modulation", "pilot",
              "--keying", "ook")
    assert out.count("track ") == 2
    for payload in sent:
        assert payload.hex() in out


def test_stream_a_file_to_the_in_process_firmware(tmp_path: Path) -> None:
    data = tmp_path / "hello.txt"
    data.write_bytes(b"hello, camera " * 8)
    out = run("stream_a_file_to_the_leds.py", str(data))
    assert out.startswith(f"{len(data.read_bytes())} bytes as ")
    sent, acked = (int(w) for w in out.split(":")[1].replace(",", "").split()[0:4:3])
    assert sent == acked > 0


@pytest.mark.slow
def test_stream_a_file_to_the_emulated_firmware_over_its_pty(
    tmp_path: Path, uno: SimulatedUno
) -> None:
    data = tmp_path / "hello.txt"
    data.write_bytes(b"hello, camera")
    out = run("stream_a_file_to_the_leds.py", str(data), "--port", str(uno.port))
    sent, acked = (int(w) for w in out.split(":")[1].replace(",", "").split()[0:4:3])
    assert sent == acked > 0
