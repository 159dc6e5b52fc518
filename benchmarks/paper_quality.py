"""The quality targets of the positioning algorithm on the paper's scenario, over many seeds.

    .venv/bin/python benchmarks/paper_quality.py --seeds 1000 --json out.json

Runs the paper's simulation (8 drones, d_r = 0.12 m, the 6 m square area, 1 m/s, heights
3 m to 7 m; ``--scenario`` to change it) once per seed with the paper policy and once with the
straight baseline (no avoidance), over ``--workers`` processes (default 2), and checks:

* paper policy: zero overlap frames, zero deadlocks, every drone arrives;
* added moving distance under 1 m for at least 90 % of the drones that detoured
  (the paper reports about 50 %);
* wait time within 1 s for at least 90 % of the drones that waited (the paper: most cases);
* the straight baseline shows overlap frames on the same seeds (the check is not vacuous).

It prints PASS or FAIL per target with the figure, the seeds that broke a hard target, and
with ``--json`` writes all of it; the exit code is 1 if a target fails. Not a timed test.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from flight.scenario import Scenario, load_scenario  # noqa: E402
from flight.sim import simulate_run  # noqa: E402

_SCENARIO: Scenario | None = None


def _init(path: str | None) -> None:
    global _SCENARIO
    _SCENARIO = (load_scenario(path) if path else Scenario()).validate()


def _one(seed: int) -> dict[str, Any]:
    """Both policies on one seed; only the figures travel back to the parent."""
    assert _SCENARIO is not None
    out: dict[str, Any] = {"seed": seed}
    for policy in ("paper", "straight"):
        r = simulate_run(_SCENARIO, seed, policy, record=False)
        out[policy] = {
            "overlap_frames": int(r.overlap_frames),
            "deadlock": bool(r.deadlock),
            "drones": len(r.drones),
            "arrived": int(r.arrived.sum()),
            "blocked": int(r.blocked.sum()),
            "startup_overlaps": len(r.startup_overlaps),
            "added_distance_m": [float(a) for a in r.added_distance_m],
            "wait_time_s": [float(w) for w in r.waited_s],
            "sim_seconds": float(r.sim_seconds),
        }
    return out


def _summary(rows: list[dict[str, Any]], policy: str) -> dict[str, Any]:
    per = [row[policy] for row in rows]
    added = np.array([a for p in per for a in p["added_distance_m"]])
    waits = np.array([w for p in per for w in p["wait_time_s"]])
    drones = sum(p["drones"] for p in per)
    return {
        "runs": len(per),
        "drones": drones,
        "overlap_frames": sum(p["overlap_frames"] for p in per),
        "runs_with_overlap": sum(p["overlap_frames"] > 0 for p in per),
        "deadlocks": sum(p["deadlock"] for p in per),
        "arrived_fraction": sum(p["arrived"] for p in per) / max(drones, 1),
        "destination_blocked": sum(p["blocked"] for p in per),
        "startup_overlaps": sum(p["startup_overlaps"] for p in per),
        "detouring_drones": int(added.size),
        "waiting_drones": int(waits.size),
        "added_under_1m_fraction": float(np.mean(added < 1.0)) if added.size else None,
        "added_distance_m_median": float(np.median(added)) if added.size else None,
        "added_distance_m_p90": float(np.percentile(added, 90)) if added.size else None,
        "wait_within_1s_fraction": float(np.mean(waits <= 1.0 + 1e-9)) if waits.size else None,
        "wait_time_s_median": float(np.median(waits)) if waits.size else None,
        "wait_time_s_p90": float(np.percentile(waits, 90)) if waits.size else None,
        "sim_seconds": sum(p["sim_seconds"] for p in per),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=1000, help="runs per policy (default 1000)")
    ap.add_argument("--seed", type=int, default=0, help="first seed")
    ap.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    ap.add_argument("--scenario", type=str, help="scenario TOML (default: the paper's)")
    ap.add_argument("--json", type=Path, dest="json_path")
    args = ap.parse_args(argv)
    if args.seeds < 1 or args.workers < 1:
        ap.error("--seeds and --workers must be >= 1")

    seeds = list(range(args.seed, args.seed + args.seeds))
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    ctx = multiprocessing.get_context("fork" if sys.platform != "win32" else "spawn")
    with ctx.Pool(args.workers, initializer=_init, initargs=(args.scenario,)) as pool:
        for row in pool.imap(_one, seeds, chunksize=4):
            rows.append(row)
            if len(rows) % 50 == 0 or len(rows) == len(seeds):
                print(
                    f"\r{len(rows)}/{len(seeds)} seeds, {time.perf_counter() - t0:.0f} s",
                    end="\n" if len(rows) == len(seeds) else "",
                    file=sys.stderr,
                    flush=True,
                )
    wall = time.perf_counter() - t0

    paper, straight = _summary(rows, "paper"), _summary(rows, "straight")
    bad = {
        "overlap": [r["seed"] for r in rows if r["paper"]["overlap_frames"] > 0],
        "deadlock": [r["seed"] for r in rows if r["paper"]["deadlock"]],
        "not_all_arrived": [
            r["seed"] for r in rows if r["paper"]["arrived"] < r["paper"]["drones"]
        ],
    }

    def frac(v: float | None) -> str:
        return "n/a" if v is None else f"{100 * v:.1f} %"

    targets = [
        (
            "zero overlap frames (paper policy)",
            paper["overlap_frames"] == 0,
            f"{paper['overlap_frames']} frames in {paper['runs_with_overlap']} runs",
        ),
        ("zero deadlocks", paper["deadlocks"] == 0, f"{paper['deadlocks']} runs at the time limit"),
        (
            "all drones arrive",
            paper["arrived_fraction"] == 1.0,
            f"{frac(paper['arrived_fraction'])} arrived, {paper['destination_blocked']} blocked",
        ),
        (
            "added distance < 1 m for >= 90 % of detouring drones",
            paper["added_under_1m_fraction"] is not None
            and paper["added_under_1m_fraction"] >= 0.9,
            f"{frac(paper['added_under_1m_fraction'])} of {paper['detouring_drones']} "
            "(paper: about 50 %)",
        ),
        (
            "wait <= 1 s for >= 90 % of waiting drones",
            paper["wait_within_1s_fraction"] is None or paper["wait_within_1s_fraction"] >= 0.9,
            f"{frac(paper['wait_within_1s_fraction'])} of {paper['waiting_drones']} "
            "(paper: most cases)",
        ),
        (
            "straight baseline shows overlap frames",
            straight["overlap_frames"] > 0,
            f"{straight['overlap_frames']} frames in {straight['runs_with_overlap']} runs",
        ),
    ]
    print(
        f"paper's scenario, {len(seeds)} seeds ({seeds[0]}..{seeds[-1]}), "
        f"{args.workers} workers, {wall:.0f} s wall"
    )
    width = max(len(t[0]) for t in targets)
    for name, ok, figure in targets:
        print(f"  {'PASS' if ok else 'FAIL'}  {name.ljust(width)}  {figure}")
    for what, which in bad.items():
        if which:
            print(
                f"  seeds with {what.replace('_', ' ')}: {which[:20]}"
                f"{' ...' if len(which) > 20 else ''}"
            )
    if args.json_path:
        out = {
            "seeds": len(seeds),
            "first_seed": seeds[0],
            "workers": args.workers,
            "wall_seconds": wall,
            "scenario": args.scenario or "default (paper)",
            "targets": [{"target": n, "pass": ok, "figure": f} for n, ok, f in targets],
            "paper": paper,
            "straight": straight,
            "failing_seeds": bad,
        }
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
        print(f"written to {args.json_path}")
    return 0 if all(ok for _, ok, _ in targets) else 1


if __name__ == "__main__":
    sys.exit(main())
