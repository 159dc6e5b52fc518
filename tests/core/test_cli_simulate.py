"""``flight simulate`` as a user runs it: a real process, its JSON, its figures, its table."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from flight.cli import main
from flight.scenario import Scenario
from flight.sim import evaluate

REPO = Path(__file__).resolve().parents[2]
REQUIRED = {
    "runs": int,
    "drones": int,
    "policy": str,
    "seed": int,
    "overlap_frames": int,
    "arrived_fraction": float,
    "deadlocks": int,
    "added_distance_m": list,
    "wait_time_s": list,
    "detoured_fraction": float,
    "sim_seconds": float,
    "wall_seconds": float,
}
PNG = b"\x89PNG\r\n\x1a\n"


def _flight(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run(
        [sys.executable, "-m", "flight.cli", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


@pytest.fixture(scope="module")
def paper_run(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[subprocess.CompletedProcess[str], dict[str, object], Path]:
    out = tmp_path_factory.mktemp("simulate")
    json_path, plots = out / "metrics" / "run.json", out / "plots"
    proc = _flight(
        "simulate", "--runs", "2", "--json", str(json_path), "--plots", str(plots), cwd=out
    )
    assert proc.returncode == 0, proc.stderr
    return proc, json.loads(json_path.read_text(encoding="utf-8")), plots


def test_json_has_the_documented_keys_with_their_types(
    paper_run: tuple[subprocess.CompletedProcess[str], dict[str, object], Path],
) -> None:
    _, data, _ = paper_run
    for key, kind in REQUIRED.items():
        assert key in data, key
        value = data[key]
        if kind is float:
            assert isinstance(value, int | float) and not isinstance(value, bool), key
            assert math.isfinite(float(value)), key
        else:
            assert isinstance(value, kind) and not isinstance(value, bool), key
    for key in ("added_distance_m", "wait_time_s"):
        assert all(isinstance(v, int | float) for v in data[key]), key  # type: ignore[attr-defined]


def test_json_describes_the_papers_evaluation_consistently(
    paper_run: tuple[subprocess.CompletedProcess[str], dict[str, object], Path],
) -> None:
    _, data, _ = paper_run
    assert (data["runs"], data["drones"], data["policy"], data["seed"]) == (2, 8, "paper", 0)
    total = 2 * 8
    added = data["added_distance_m"]
    waits = data["wait_time_s"]
    assert isinstance(added, list) and isinstance(waits, list)
    assert len(added) == round(float(data["detoured_fraction"]) * total)  # type: ignore[arg-type]
    assert all(a >= -1e-9 for a in added)  # flown minus straight line: never shorter
    assert all(w > 0 and abs(w / 0.05 - round(w / 0.05)) < 1e-6 for w in waits)  # whole steps
    assert 0.0 <= float(data["arrived_fraction"]) <= 1.0  # type: ignore[arg-type]
    assert 0 <= int(data["deadlocks"]) <= 2  # type: ignore[call-overload]
    assert data["overlap_frames"] == 0
    assert float(data["sim_seconds"]) > 0 and float(data["wall_seconds"]) > 0  # type: ignore[arg-type]
    # What the process wrote is what the simulator computes for the same seeds.
    here = evaluate(Scenario(), 2, 0, "paper").summary()
    for key in REQUIRED:
        if key != "wall_seconds":
            assert data[key] == pytest.approx(here[key]), key


def test_the_figures_are_written_as_png(
    paper_run: tuple[subprocess.CompletedProcess[str], dict[str, object], Path],
) -> None:
    _, _, plots = paper_run
    names = {p.name for p in plots.glob("*.png")}
    # The paper's two figures, the trajectories (above and camera), the image over time.
    assert {"added_distance.png", "wait_time.png", "trajectories.png", "camera_image.png"} <= names
    for p in plots.glob("*.png"):
        data = p.read_bytes()
        assert data.startswith(PNG) and len(data) > 5_000, p.name


def test_the_comparison_table_is_printed(
    paper_run: tuple[subprocess.CompletedProcess[str], dict[str, object], Path],
) -> None:
    proc, data, _ = paper_run
    out = proc.stdout
    assert "2 runs of 8 drones, policy paper" in out
    header = next(line for line in out.splitlines() if line.startswith("metric"))
    assert "this run" in header and "paper" in header and "straight baseline" in header
    overlap = next(line for line in out.splitlines() if line.startswith("overlap frames"))
    assert overlap.split()[2] == str(data["overlap_frames"])
    assert "added < 1 m" in out and "about 50 %" in out and "wait <= 1 s" in out
    assert "metrics written to" in out and "figures written to" in out


def test_the_straight_baseline_policy(tmp_path: Path) -> None:
    json_path = tmp_path / "straight.json"
    proc = _flight(
        "simulate",
        "--policy",
        "straight",
        "--runs",
        "1",
        "--seed",
        "5",
        "--drones",
        "6",
        "--json",
        str(json_path),
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(json_path.read_text(encoding="utf-8"))
    assert (data["policy"], data["runs"], data["drones"], data["seed"]) == ("straight", 1, 6, 5)
    assert data["added_distance_m"] == [] and data["wait_time_s"] == []
    assert data["detoured_fraction"] == 0.0 and "baseline" not in data


def test_a_bad_option_exits_with_2_and_says_why(tmp_path: Path) -> None:
    proc = _flight("simulate", "--runs", "0", cwd=tmp_path)
    assert proc.returncode == 2
    assert "--runs" in proc.stderr and "must be >= 1, got 0" in proc.stderr
    assert proc.stdout == ""


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--runs", "many"], "must be a whole number, got 'many'"),
        (["--drones", "-3"], "must be >= 1, got -3"),
        (["--policy", "random"], "invalid choice: 'random'"),
        (["--dt", "nan"], "must be a finite number > 0, got 'nan'"),
        (["--dt", "0"], "must be a finite number > 0, got '0'"),
        (["--speed", "-1"], "must be a finite number > 0, got '-1'"),
        (["--wait-timeout", "0"], "must be a finite number > 0, got '0'"),
        (["--dt", "2"], "sim.dt_s must be in (0, 1] s, got 2.0"),
        (["--seed", "1.5"], "invalid int value: '1.5'"),
    ],
)
def test_bad_options_are_refused_with_exit_code_2(
    args: list[str], words: str, capsys: pytest.CaptureFixture[str]
) -> None:
    try:
        code = main(["simulate", "--runs", "1", *args])
    except SystemExit as e:  # argparse refuses before anything runs
        code = e.code  # type: ignore[assignment]
    assert code == 2
    assert words in capsys.readouterr().err


def test_a_bad_scenario_file_is_refused_with_exit_code_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[planner]\nspeeed_mps = 2.0\n", encoding="utf-8")
    assert main(["simulate", "--scenario", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "flight simulate: error:" in err and "unknown key 'speeed_mps'" in err
    assert main(["simulate", "--scenario", str(tmp_path / "missing.toml")]) == 2
    assert "cannot read scenario file" in capsys.readouterr().err


def test_drones_contradicting_a_scenarios_fixed_drones_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fixed = tmp_path / "fixed.toml"
    fixed.write_text(
        "[[drones]]\nid = 1\nstart = [0.0, 8.0, 3.0]\ndestination = [1.0, 8.0, 3.0]\n",
        encoding="utf-8",
    )
    assert main(["simulate", "--scenario", str(fixed), "--drones", "3"]) == 2
    assert "--drones 3 contradicts the scenario's 1 fixed drones" in capsys.readouterr().err


def test_in_a_log_progress_is_one_line_per_stage_without_carriage_returns(tmp_path: Path) -> None:
    proc = _flight("simulate", "--runs", "3", cwd=tmp_path)  # stderr is a pipe, not a terminal
    assert proc.returncode == 0, proc.stderr
    assert "\r" not in proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 2
    assert lines[0].startswith("simulate (paper): 3/3 runs in ")
    assert lines[1].startswith("simulate (straight): 3/3 runs in ")


def test_on_a_terminal_progress_is_a_bar() -> None:
    import io

    from flight.cli import Progress

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    stream = Tty()
    bar = Progress("simulate (paper)", stream)
    bar.t0 -= 1.0  # the work has taken more than a moment
    bar(1, 2)
    bar(2, 2)
    assert stream.getvalue().count("\r") == 2 and "[" in stream.getvalue()


def test_gnss_bias_overlaps_on_the_truth_unless_the_camera_corrects_the_positions(
    tmp_path: Path,
) -> None:
    out = {}
    for name, extra in (("plain", []), ("camera", ["--camera-feedback"])):
        path = tmp_path / f"{name}.json"
        proc = _flight(
            "simulate",
            "--runs",
            "4",
            "--gnss-bias",
            "1.0",
            *extra,
            "--json",
            str(path),
            cwd=tmp_path,
        )
        assert proc.returncode == 0, proc.stderr
        assert "shared positions off the truth in the image by" in proc.stdout
        out[name] = json.loads(path.read_text(encoding="utf-8"))
    assert out["plain"]["overlap_frames"] > 0  # the planner believed them clear
    assert out["camera"]["overlap_frames"] == 0
    assert out["camera"]["camera_fraction"] > 0.9
    assert out["camera"]["image_error_px_max"] < out["plain"]["image_error_px_max"] / 5
    assert "camera_fraction" not in out["plain"]


def test_a_bad_gnss_bias_is_refused_naming_the_value(tmp_path: Path) -> None:
    proc = _flight("simulate", "--gnss-bias", "-0.5", cwd=tmp_path)
    assert proc.returncode == 2
    assert "--gnss-bias: must be a finite number >= 0, got '-0.5'" in proc.stderr
