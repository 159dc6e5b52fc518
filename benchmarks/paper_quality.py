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

With ``--gnss-bias SIGMA_M`` (issue 11) the shared positions carry a GNSS error (a Gauss-Markov
bias of SIGMA_M per horizontal axis, half of it vertically, time constant ``--gnss-tau``, default
60 s, smoothed by the flight controller's estimator with 1 s) and every seed is flown four ways,
all judged on the true positions: (a) the planner as today (the drones share no uncertainty),
(b) uncertainty-widened no-entry areas (they share their GNSS sigma), (c) camera feedback (the
camera's measurements fused with GNSS, ``flight.estimate``), and the straight baseline. The
targets are then (c)'s: zero overlap frames, at least 99 % of the drones arrive, added distance
under 1 m for at least 90 % of the detouring drones; and (a) shows overlap frames (the error is
real). Without ``--gnss-bias`` the run is exactly the one above.
"""

from __future__ import annotations

import argparse
import dataclasses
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
_CASES: dict[str, tuple[Scenario, str]] = {}

CASES_WITH_GNSS = {
    "a": "(a) planner as today",
    "b": "(b) uncertainty-widened areas",
    "c": "(c) camera feedback",
    "straight": "straight baseline",
}


def _init(path: str | None, gnss_bias: float = 0.0, gnss_tau: float = 60.0) -> None:
    global _SCENARIO
    _SCENARIO = (load_scenario(path) if path else Scenario()).validate()
    _CASES.clear()
    if gnss_bias <= 0:
        _CASES["paper"] = (_SCENARIO, "paper")
        _CASES["straight"] = (_SCENARIO, "straight")
        return
    sim = dataclasses.replace(_SCENARIO.sim, gnss_bias_h_m=gnss_bias, gnss_tau_s=gnss_tau)
    for case, share, camera, policy in (
        ("a", False, False, "paper"),
        ("b", True, False, "paper"),
        ("c", False, True, "paper"),
        ("straight", False, False, "straight"),
    ):
        s = dataclasses.replace(
            _SCENARIO,
            sim=dataclasses.replace(sim, share_uncertainty=share, camera_feedback=camera),
        )
        _CASES[case] = (s, policy)


def _one(seed: int) -> dict[str, Any]:
    """Every case on one seed; only the figures travel back to the parent."""
    assert _SCENARIO is not None
    out: dict[str, Any] = {"seed": seed}
    for case, (scenario, policy) in _CASES.items():
        r = simulate_run(scenario, seed, policy, record=False)  # type: ignore[arg-type]
        out[case] = {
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
        if case in CASES_WITH_GNSS and "a" in _CASES:
            out[case]["image_error_px_max"] = float(r.image_error_px.max())
            out[case]["held_uncertain"] = int(r.held_uncertain.sum())
            out[case]["miss_m"] = [float(m) for m in r.miss_m[r.arrived]]
            if r.camera_fraction is not None:
                out[case]["camera_fraction"] = float(r.camera_fraction)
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
        **_error_summary(per),
    }


def _error_summary(per: list[dict[str, Any]]) -> dict[str, Any]:
    if not per or "image_error_px_max" not in per[0]:
        return {}
    img = np.array([p["image_error_px_max"] for p in per])
    miss = np.array([m for p in per for m in p["miss_m"]])
    out: dict[str, Any] = {
        "image_error_px_max_median": float(np.median(img)),
        "image_error_px_max": float(img.max()),
        "held_uncertain": sum(p["held_uncertain"] for p in per),
        "miss_m_median": float(np.median(miss)) if miss.size else None,
    }
    if "camera_fraction" in per[0]:
        out["camera_fraction"] = float(np.mean([p["camera_fraction"] for p in per]))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=1000, help="runs per policy (default 1000)")
    ap.add_argument("--seed", type=int, default=0, help="first seed")
    ap.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    ap.add_argument("--scenario", type=str, help="scenario TOML (default: the paper's)")
    ap.add_argument("--json", type=Path, dest="json_path")
    ap.add_argument(
        "--gnss-bias",
        type=float,
        default=0.0,
        metavar="SIGMA_M",
        help="GNSS bias sigma per horizontal axis (vertical: half); 0: none",
    )
    ap.add_argument(
        "--gnss-tau",
        type=float,
        default=60.0,
        metavar="S",
        help="the bias's time constant (default 60 s)",
    )
    args = ap.parse_args(argv)
    if args.seeds < 1 or args.workers < 1:
        ap.error("--seeds and --workers must be >= 1")
    if not args.gnss_bias >= 0 or not args.gnss_tau > 0:
        ap.error(
            f"--gnss-bias must be >= 0 and --gnss-tau > 0, got {args.gnss_bias} and {args.gnss_tau}"
        )
    if args.gnss_bias > 0:
        return _main_gnss(args)

    seeds = list(range(args.seed, args.seed + args.seeds))
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    ctx = multiprocessing.get_context("fork" if sys.platform != "win32" else "spawn")
    with ctx.Pool(args.workers, initializer=_init, initargs=(args.scenario,)) as pool:
        for row in pool.imap(_one, seeds, chunksize=4):
            rows.append(row)
            if len(rows) % 50 == 0 or len(rows) == len(seeds):
                # A log gets a line per 50 seeds, not carriage returns.
                tty = sys.stderr.isatty()
                print(
                    f"{chr(13) if tty else ''}{len(rows)}/{len(seeds)} seeds, "
                    f"{time.perf_counter() - t0:.0f} s",
                    end="\n" if len(rows) == len(seeds) or not tty else "",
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
            # Seed by seed, so that two runs (before and after a change) can be compared.
            "per_seed": rows,
        }
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
        print(f"written to {args.json_path}")
    return 0 if all(ok for _, ok, _ in targets) else 1


def _main_gnss(args: argparse.Namespace) -> int:
    """The (a), (b), (c) comparison under GNSS error (see the module docstring)."""
    seeds = list(range(args.seed, args.seed + args.seeds))
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    ctx = multiprocessing.get_context("fork" if sys.platform != "win32" else "spawn")
    init = (args.scenario, args.gnss_bias, args.gnss_tau)
    with ctx.Pool(args.workers, initializer=_init, initargs=init) as pool:
        for row in pool.imap(_one, seeds, chunksize=4):
            rows.append(row)
            if len(rows) % 50 == 0 or len(rows) == len(seeds):
                print(
                    f"{len(rows)}/{len(seeds)} seeds, {time.perf_counter() - t0:.0f} s",
                    file=sys.stderr,
                    flush=True,
                )
    wall = time.perf_counter() - t0
    table = {case: _summary(rows, case) for case in CASES_WITH_GNSS}

    def frac(v: float | None) -> str:
        return "n/a" if v is None else f"{100 * v:.1f} %"

    c, a = table["c"], table["a"]
    targets = [
        (
            "(c) zero overlap frames on the truth",
            c["overlap_frames"] == 0,
            f"{c['overlap_frames']} frames in {c['runs_with_overlap']} runs",
        ),
        (
            "(c) >= 99 % of drones arrive",
            c["arrived_fraction"] >= 0.99,
            f"{frac(c['arrived_fraction'])} arrived, {c['destination_blocked']} blocked",
        ),
        (
            "(c) added distance < 1 m for >= 90 % of detouring drones",
            c["added_under_1m_fraction"] is not None and c["added_under_1m_fraction"] >= 0.9,
            f"{frac(c['added_under_1m_fraction'])} of {c['detouring_drones']}",
        ),
        (
            "(a) shows overlap frames (the error is real)",
            a["overlap_frames"] > 0,
            f"{a['overlap_frames']} frames in {a['runs_with_overlap']} runs",
        ),
    ]
    print(
        f"paper's scenario with GNSS bias sigma {args.gnss_bias} m horizontal, "
        f"{args.gnss_bias / 2} m vertical, tau {args.gnss_tau} s; {len(seeds)} seeds "
        f"({seeds[0]}..{seeds[-1]}), {args.workers} workers, {wall:.0f} s wall"
    )
    header = (
        f"  {'case':32} {'overlap frames (runs)':>22} {'arrived':>8} {'deadlocks':>9} "
        f"{'detoured':>8} {'added<1m':>9} {'p90 m':>6} {'held':>5} {'img err px':>10}"
    )
    print(header)
    for case, label in CASES_WITH_GNSS.items():
        t = table[case]
        p90 = t["added_distance_m_p90"]
        print(
            f"  {label:32} {t['overlap_frames']:>14} ({t['runs_with_overlap']:>4}) "
            f"{frac(t['arrived_fraction']):>8} {t['deadlocks']:>9} {t['detouring_drones']:>8} "
            f"{frac(t['added_under_1m_fraction']):>9} "
            f"{'-' if p90 is None else f'{p90:.2f}':>6} {t['held_uncertain']:>5} "
            f"{t['image_error_px_max_median']:>10.1f}"
        )
    width = max(len(t[0]) for t in targets)
    for name, ok, figure in targets:
        print(f"  {'PASS' if ok else 'FAIL'}  {name.ljust(width)}  {figure}")
    if args.json_path:
        out = {
            "seeds": len(seeds),
            "first_seed": seeds[0],
            "workers": args.workers,
            "wall_seconds": wall,
            "scenario": args.scenario or "default (paper)",
            "gnss": {
                "bias_sigma_h_m": args.gnss_bias,
                "bias_sigma_v_m": args.gnss_bias / 2,
                "tau_s": args.gnss_tau,
                "smoothing_s": 1.0,
            },
            "targets": [{"target": n, "pass": ok, "figure": f} for n, ok, f in targets],
            **{case: table[case] for case in CASES_WITH_GNSS},
            "failing_seeds_c": {
                "overlap": [r["seed"] for r in rows if r["c"]["overlap_frames"] > 0],
                "not_all_arrived": [
                    r["seed"] for r in rows if r["c"]["arrived"] < r["c"]["drones"]
                ],
            },
        }
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
        print(f"written to {args.json_path}")
    return 0 if all(ok for _, ok, _ in targets) else 1


if __name__ == "__main__":
    sys.exit(main())
