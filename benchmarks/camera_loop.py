"""What position accuracy the paper's densities need, and what the camera loop needs from the
edge server: the paper's scenario over many seeds, judged on the true positions.

    .venv/bin/python benchmarks/camera_loop.py --seeds 100 --json out.json

Two sweeps (issue 11), each row one configuration flown on the same seeds:

* ``accuracy``: GNSS bias sigma (horizontal; vertical half, tau 60 s) from 2 cm to 1 m, with the
  planner as today (a) and with uncertainty-widened areas (b): which accuracy keeps the image
  free of overlaps without the camera, and what the widening costs;
* ``edge``: camera feedback (c) under GNSS bias 1 m, with the edge server's latency, pixel
  error, frame rate and missed frames made worse one at a time than the defaults (0.1 s, 1 px,
  20 Hz, 5 %);
* ``spec``: camera feedback (c) under GNSS bias 1 m with the edge server made *better*: latency
  0.1 s down to none by pixel error 1 px down to 0.3 px, each row against issue 11's targets
  (0 overlap frames, >= 99 % arrived, >= 90 % of the detours adding < 1 m); and one ablation,
  ``widening only``: the defaults, but every drone shares its **true** position with the sigma
  the fusion claims, so the planner's widening is all that differs from a run without error
  (it wraps the simulator's private position-error model; a measurement, not a setting).

Prints a table per sweep and writes every figure with ``--json``. Not a timed test.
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

from flight.scenario import Scenario  # noqa: E402
from flight.sim import simulate_run  # noqa: E402

ACCURACY = [
    {"case": case, "gnss_bias_h_m": sigma, "share_uncertainty": case == "b"}
    for sigma in (0.02, 0.05, 0.1, 0.2)
    for case in ("a", "b")
]  # (b) at 0.5 m and 1 m: every drone holds (paper_quality.py --gnss-bias 1.0)
EDGE = [
    {"case": "c", "gnss_bias_h_m": 1.0, "camera_feedback": True, **change}
    for change in (
        {"camera_latency_s": 0.3},
        {"camera_sigma_px": 4.0},
        {"camera_rate_hz": 5.0},
        {"camera_miss_rate": 0.7},
    )
]  # the defaults (0.1 s, 1 px, 20 Hz, 5 %): paper_quality.py --gnss-bias 1.0


SPEC: list[dict[str, Any]] = [
    {
        "case": "c",
        "gnss_bias_h_m": 1.0,
        "camera_feedback": True,
        "camera_latency_s": latency,
        "camera_sigma_px": sigma,
    }
    for latency in (0.1, 0.05, 0.02, 0.0)
    for sigma in (1.0, 0.5, 0.3)
] + [{"case": "c", "gnss_bias_h_m": 1.0, "camera_feedback": True, "ablation": "widening only"}]
TARGETS = {"overlap_frames": 0, "arrived_fraction": 0.99, "added_under_1m_fraction": 0.90}
"""Issue 11's targets for (c); a row meets them when it has no overlap and both fractions."""


class _TruthWithSigma:
    """Wraps the simulator's position-error model: the sigmas it would share, on the true
    positions (the ``widening only`` ablation)."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def shared(self, seq: int, t: float, truth: Any, shared: Any) -> tuple[Any, Any]:
        _, sigma = self._inner.shared(seq, t, truth, shared)
        return truth.copy(), sigma


def _one(job: tuple[dict[str, Any], int]) -> dict[str, Any]:
    config, seed = job
    settings = {k: v for k, v in config.items() if k not in ("case", "ablation")}
    sim = dataclasses.replace(Scenario().sim, **settings)
    scenario = dataclasses.replace(Scenario(), sim=sim).validate()
    if config.get("ablation") == "widening only":
        import flight.sim as sim_module

        real = sim_module._PositionError
        sim_module._PositionError = lambda *a, **k: _TruthWithSigma(real(*a, **k))  # type: ignore[misc,assignment]
        try:
            r = simulate_run(scenario, seed, record=False)
        finally:
            sim_module._PositionError = real  # type: ignore[misc]
    else:
        r = simulate_run(scenario, seed, record=False)
    return {
        "overlap_frames": int(r.overlap_frames),
        "arrived": int(r.arrived.sum()),
        "drones": len(r.drones),
        "deadlock": bool(r.deadlock),
        "blocked": int(r.blocked.sum()),
        "held": int(r.held_uncertain.sum()),
        "added": [float(a) for a in r.added_distance_m],
        "image_error_px_max": float(r.image_error_px.max()),
        "camera_fraction": r.camera_fraction,
    }


def _row(config: dict[str, Any], runs: list[dict[str, Any]]) -> dict[str, Any]:
    added = np.array([a for r in runs for a in r["added"]])
    drones = sum(r["drones"] for r in runs)
    cams = [r["camera_fraction"] for r in runs if r["camera_fraction"] is not None]
    return {
        "config": config,
        "runs": len(runs),
        "overlap_frames": sum(r["overlap_frames"] for r in runs),
        "runs_with_overlap": sum(r["overlap_frames"] > 0 for r in runs),
        "arrived_fraction": sum(r["arrived"] for r in runs) / max(drones, 1),
        "deadlocks": sum(r["deadlock"] for r in runs),
        "destination_blocked": sum(r["blocked"] for r in runs),
        "held_uncertain": sum(r["held"] for r in runs),
        "detouring_drones": int(added.size),
        "added_under_1m_fraction": float(np.mean(added < 1.0)) if added.size else None,
        "added_distance_m_p90": float(np.percentile(added, 90)) if added.size else None,
        "image_error_px_max_median": float(np.median([r["image_error_px_max"] for r in runs])),
        "camera_fraction": float(np.mean(cams)) if cams else None,
    }


def _meets_targets(row: dict[str, Any]) -> bool:
    under = row["added_under_1m_fraction"]
    return (
        row["overlap_frames"] == TARGETS["overlap_frames"]
        and row["arrived_fraction"] >= TARGETS["arrived_fraction"]
        and under is not None
        and under >= TARGETS["added_under_1m_fraction"]
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sweep", choices=("accuracy", "edge", "spec", "both"), default="both")
    ap.add_argument("--json", type=Path, dest="json_path")
    args = ap.parse_args(argv)
    sweeps: dict[str, list[dict[str, Any]]] = {"accuracy": ACCURACY, "edge": EDGE, "spec": SPEC}
    # "both": the two sweeps of issue 11's first measurements, as before the spec sweep.
    chosen = ["accuracy", "edge"] if args.sweep == "both" else [args.sweep]
    t0 = time.perf_counter()
    out: dict[str, Any] = {"seeds": args.seeds, "workers": args.workers}
    ctx = multiprocessing.get_context("fork" if sys.platform != "win32" else "spawn")
    with ctx.Pool(args.workers) as pool:
        for name in chosen:
            rows = []
            print(
                f"{name}: {args.seeds} seeds per row; overlap frames (runs), arrived, "
                "deadlocks, held (too uncertain), detours < 1 m, image error (px, median of "
                "each run's worst), camera-corrected"
                + ("; issue 11's targets met?" if name == "spec" else ""),
                flush=True,
            )
            for config in sweeps[name]:
                runs = pool.map(_one, [(config, s) for s in range(args.seeds)], chunksize=2)
                row = _row(config, runs)
                rows.append(row)
                label = ", ".join(f"{k}={v}" for k, v in config.items() if k != "case")
                under = row["added_under_1m_fraction"]
                cam = row["camera_fraction"]
                print(
                    f"  {label:70} {row['overlap_frames']:>6} ({row['runs_with_overlap']:>3}) "
                    f"{100 * row['arrived_fraction']:6.1f} % {row['deadlocks']:>4} "
                    f"{row['held_uncertain']:>5} "
                    f"{'-' if under is None else f'{100 * under:.1f} %':>8} "
                    f"{row['image_error_px_max_median']:7.1f} "
                    f"{'-' if cam is None else f'{100 * cam:.1f} %'}"
                    + (f"  {'met' if _meets_targets(row) else 'missed'}" if name == "spec" else ""),
                    flush=True,
                )
            out[name] = rows
    out["wall_seconds"] = time.perf_counter() - t0
    if args.json_path:
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
        print(f"written to {args.json_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
