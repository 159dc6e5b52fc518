"""Side by side on real PX4 SIH: the runner's arrival, hold and landing against PX4's own.

Each pair of runs starts a fresh PX4 SIH instance on the ground below the same start, takes off
to the start's height and then flies to the same target 3 m away:

* **runner**: ``flight run --dest TARGET --hold-for 15`` (offboard velocity setpoints, the
  approach of ``flight.runner.FLIGHT_APPROACH``, then its position hold);
* **PX4**: PX4's own reposition to the target (MAV_CMD_DO_REPOSITION), its own hold there, and
  then PX4's LAND;
* **runner, landing**: ``flight run --dest TARGET --on-arrival land``;
* with ``--compare-tree DIR``, also **the other code's landing**: the same command from another
  checkout (for example ``git worktree add /tmp/base <commit>``), in the same pair, so that a
  change to the landing is judged against its base on the same machine at the same time.

``--land-only`` leaves out the runner's hold flight (the touchdown figures alone).

Judged on what PX4 reports on its ground-station link (its estimate; SIH keeps its true state
to itself), the same recorder for both. Hold error: the distance to the target over the 10 s
after the vehicle first comes within 0.5 m of it. Touchdown error: the horizontal distance to
the target where PX4 reports the vehicle on the ground.

    PX4_DIR=<build> .venv/bin/python benchmarks/px4_hold.py --pairs 3 \
        --json benchmarks/results/px4_hold.json
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from flight._demo import EmbeddedBroker, _GcsRecorder  # noqa: E402
from flight.camera import Camera  # noqa: E402
from flight.frames import CameraFrame  # noqa: E402
from flight.scenario import GeodeticPose  # noqa: E402
from flight.vehicle import MavsdkVehicle, forward_mavsdk_logs  # noqa: E402
from sitl import Geodetic, launch  # noqa: E402

GROUND_ALT_M = 488.0
POSE = GeodeticPose(47.397742, 8.545594, GROUND_ALT_M + 1.0, heading_deg=30.0)
FRAME = CameraFrame(POSE)
CAMERA = Camera.simulation()
START = (0.0, 6.0, 2.0)
TARGET = (3.0, 6.0, 2.0)
NEAR_M = 0.5
HOLD_WINDOW_S = 10.0
URL = "udpin://127.0.0.1:14540"


def _takeoff_alt() -> float:
    return float(CAMERA.height_above_ground(np.array(START)))


class Run:
    """One PX4 instance from the ground below START, with its ground-station recorder."""

    def __init__(self, workdir: Path) -> None:
        self.workdir = workdir
        self.gcs = workdir / "gcs.jsonl"
        self.recorder = _GcsRecorder(self.gcs, 1)

    def __enter__(self) -> Run:
        lat, lon, alt = FRAME.ground_below(START, GROUND_ALT_M)
        self.recorder.start()
        launch.up_px4(1, starts=[Geodetic(lat, lon, alt)], run_dir=self.workdir / "px4")
        return self

    def __exit__(self, *exc: object) -> None:
        launch.down(self.workdir / "px4")
        self.recorder.stop()

    def samples(self) -> list[dict[str, Any]]:
        out = []
        for line in self.gcs.read_text().splitlines():
            try:
                rec = json.loads(line)
            except ValueError:
                continue
            v = rec["vehicles"][0]
            out.append({"t": rec["t"], "pos": FRAME.from_geodetic(v["lat"], v["lon"], v["alt"]),
                        "landed": v["landed_state"], "mode": v["mode"]})  # fmt: skip
        return out


def hold_errors(samples: list[dict[str, Any]]) -> list[float]:
    """Distances to the target over HOLD_WINDOW_S after first coming within NEAR_M of it."""
    d = [(s["t"], math.dist(s["pos"], TARGET)) for s in samples]
    first = next((t for t, e in d if e <= NEAR_M), None)
    if first is None:
        return []
    return [e for t, e in d if first <= t <= first + HOLD_WINDOW_S]


def touchdown_error(samples: list[dict[str, Any]]) -> float:
    """Horizontal distance to the target where the vehicle is first on the ground after having
    been in the air (NaN if it never landed)."""
    flew = False
    for s in samples:
        if s["landed"] != "ON_GROUND":
            flew = True
        elif flew:
            return math.dist(s["pos"][:2], TARGET[:2])
    return math.nan


async def fly_runner(
    workdir: Path, broker: EmbeddedBroker, *extra: str, repo: Path = REPO
) -> list[dict[str, Any]]:
    with Run(workdir) as run:
        p = POSE
        argv = [
            sys.executable, "-m", "flight.cli", "run", "--drone-id", "1",
            "--dest=" + ",".join(f"{c:g}" for c in TARGET), "--connect", URL,
            "--broker", broker.url, "--takeoff-alt", f"{_takeoff_alt():.3f}",
            "--camera", f"{p.lat_deg},{p.lon_deg},{p.alt_amsl_m},{p.heading_deg},{p.pitch_deg}",
            "--log", str(workdir / "runner.jsonl"), *extra,
        ]  # fmt: skip
        env = {**os.environ, "PYTHONPATH": str(repo)}
        with (workdir / "runner.out").open("wb") as out:
            proc = await asyncio.create_subprocess_exec(
                *argv, stdout=out, stderr=asyncio.subprocess.STDOUT, env=env, cwd=str(repo)
            )
            code = await asyncio.wait_for(proc.wait(), 180)
        if code != 0:
            raise RuntimeError(f"flight run exited {code}: {(workdir / 'runner.out').read_text()}")
        await asyncio.sleep(1.0)
        return run.samples()


async def fly_px4(workdir: Path) -> list[dict[str, Any]]:
    with Run(workdir) as run:
        v = MavsdkVehicle(URL, system_id=1)
        await v.connect(30)
        try:
            await v.wait_ready(60)
            await v.arm()
            await v.takeoff(_takeoff_alt(), 60)
            lat, lon, alt = FRAME.to_geodetic(TARGET)
            await v.reposition(lat, lon, alt)
            deadline = time.monotonic() + 40.0
            first: float | None = None
            while time.monotonic() < deadline:
                s = run.samples()
                if first is None and s and math.dist(s[-1]["pos"], TARGET) <= NEAR_M:
                    first = time.monotonic()
                if first is not None and time.monotonic() - first > HOLD_WINDOW_S + 0.5:
                    break
                await asyncio.sleep(0.1)
            await v.land()
            await v.wait_landed(90)
        finally:
            await v.close()
        await asyncio.sleep(1.0)
        return run.samples()


def _stats(values: list[float]) -> dict[str, float]:
    a = np.asarray([x for x in values if math.isfinite(x)])
    if a.size == 0:
        return {"median": math.nan, "p95": math.nan, "n": 0}
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "n": int(a.size)}


async def main_async(args: argparse.Namespace) -> dict[str, Any]:
    base = Path(tempfile.mkdtemp(prefix="px4-hold-"))
    broker = EmbeddedBroker(base / "mosquitto.log")
    broker.start()
    rows: list[dict[str, Any]] = []
    try:
        for k in range(args.pairs):
            d = base / f"pair{k}"
            for sub in ("runner", "px4", "runner_land", "compare_land"):
                (d / sub).mkdir(parents=True)
            runner = (
                [] if args.land_only else await fly_runner(d / "runner", broker, "--hold-for", "15")
            )
            px4 = await fly_px4(d / "px4")
            land = await fly_runner(d / "runner_land", broker, "--on-arrival", "land")
            other = None
            if args.compare_tree is not None:
                other = await fly_runner(
                    d / "compare_land", broker, "--on-arrival", "land", repo=args.compare_tree
                )
            rows.append(judge_pair(k, runner, px4, land, other))
    finally:
        broker.close()
    print(f"recordings kept in {base} (judge them again with --rejudge {base})")
    return summarise(rows)


def judge_pair(
    k: int,
    runner: list[dict[str, Any]],
    px4: list[dict[str, Any]],
    land: list[dict[str, Any]],
    other_land: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    row: dict[str, Any] = {
        "pair": k,
        "runner_hold": _stats(hold_errors(runner)),
        "px4_hold": _stats(hold_errors(px4)),
        "runner_touchdown_m": touchdown_error(land),
        "px4_touchdown_m": touchdown_error(px4),
    }
    if other_land:
        row["compare_touchdown_m"] = touchdown_error(other_land)
    print(
        f"pair {k}: hold error median/p95 runner {row['runner_hold']['median']:.2f}/"
        f"{row['runner_hold']['p95']:.2f} m, PX4 {row['px4_hold']['median']:.2f}/"
        f"{row['px4_hold']['p95']:.2f} m; touchdown runner "
        f"{row['runner_touchdown_m']:.2f} m, PX4 {row['px4_touchdown_m']:.2f} m"
        + (
            f", other code {row['compare_touchdown_m']:.2f} m"
            if "compare_touchdown_m" in row
            else ""
        ),
        flush=True,
    )
    return row


def rejudge(base: Path) -> dict[str, Any]:
    """The figures of a kept run folder (``pair<k>/{runner,px4,runner_land}/gcs.jsonl``)."""
    rows = []
    pairs = sorted(base.glob("pair*"), key=lambda p: int(p.name[4:]))
    if not pairs:
        raise SystemExit(f"px4_hold: no pair<k> folders in {base}")
    for d in pairs:
        samples = []
        for sub in ("runner", "px4", "runner_land", "compare_land"):
            run = Run.__new__(Run)
            run.gcs = d / sub / "gcs.jsonl"
            samples.append(run.samples() if run.gcs.exists() else [])
        rows.append(judge_pair(int(d.name[4:]), *samples))
    return summarise(rows)


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    def med(key: str, stat: str) -> float:
        return float(np.median([r[key][stat] for r in rows]))

    def med_td(key: str) -> float:
        return float(np.nanmedian([r[key] for r in rows]))

    summary = {
        "pairs": len(rows),
        "start": START,
        "target": TARGET,
        "hold_window_s": HOLD_WINDOW_S,
        "runner_hold_median_m": med("runner_hold", "median"),
        "runner_hold_p95_m": med("runner_hold", "p95"),
        "px4_hold_median_m": med("px4_hold", "median"),
        "px4_hold_p95_m": med("px4_hold", "p95"),
        "runner_touchdown_m": med_td("runner_touchdown_m"),
        "px4_touchdown_m": med_td("px4_touchdown_m"),
        "runs": rows,
        "load_before": os.getloadavg()[0],
    }
    if all("compare_touchdown_m" in r for r in rows):
        summary["compare_touchdown_m"] = med_td("compare_touchdown_m")
    worse_hold = max(
        summary["runner_hold_median_m"] - summary["px4_hold_median_m"],
        summary["runner_hold_p95_m"] - summary["px4_hold_p95_m"],
    )
    worse_land = summary["runner_touchdown_m"] - summary["px4_touchdown_m"]
    summary["hold_target_met"] = bool(worse_hold <= 0.1)
    summary["touchdown_target_met"] = bool(worse_land <= 0.1)
    print(
        f"\nmedian over {len(rows)} pairs | hold error median / p95 | touchdown\n"
        f"runner | {summary['runner_hold_median_m']:.2f} / {summary['runner_hold_p95_m']:.2f} m"
        f" | {summary['runner_touchdown_m']:.2f} m\n"
        f"PX4    | {summary['px4_hold_median_m']:.2f} / {summary['px4_hold_p95_m']:.2f} m"
        f" | {summary['px4_touchdown_m']:.2f} m\n"
        f"runner worse by at most {worse_hold:+.2f} m (hold), {worse_land:+.2f} m (touchdown);"
        f" target 0.10 m: {'met' if summary['hold_target_met'] else 'MISSED'} / "
        f"{'met' if summary['touchdown_target_met'] else 'MISSED'}"
    )
    if "compare_touchdown_m" in summary:
        print(f"the other code's touchdown: {summary['compare_touchdown_m']:.2f} m")
    return summary


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=3, help="pairs of runs (default 3)")
    ap.add_argument("--json", type=Path, help="write the figures here")
    ap.add_argument(
        "--rejudge", type=Path, metavar="DIR",
        help="judge the recordings a previous run kept in DIR again, without flying",
    )  # fmt: skip
    ap.add_argument(
        "--land-only", action="store_true",
        help="leave out the runner's hold flight: PX4's own flight and the landings only",
    )  # fmt: skip
    ap.add_argument(
        "--compare-tree", type=Path, metavar="DIR",
        help="also fly the landing with the runner of the checkout in DIR, in every pair",
    )  # fmt: skip
    args = ap.parse_args()
    if args.rejudge is not None:
        summary = rejudge(args.rejudge)
        summary["rejudged_from"] = str(args.rejudge)
        summary["load_before"] = None  # not known from the recordings
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(summary, indent=2) + "\n")
        return 0
    if not os.environ.get("PX4_DIR"):
        print("px4_hold: set PX4_DIR to a PX4 v1.16 SITL build folder", file=sys.stderr)
        return 2
    forward_mavsdk_logs()  # MAVSDK's own lines to logging (silent here), not to stdout
    summary = asyncio.run(main_async(args))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
