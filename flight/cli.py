"""``flight``: simulate the paper's evaluation, fly one drone, or run the whole demo.

flight simulate [--drones 8] [--runs 10] [--seed 0] [--policy paper|straight] ...
flight run --drone-id 1 --dest 3,5,4 [...]
flight demo [--drones 8] [...]
flight sitl-up --scenario FILE [...]   (python -m sitl up with a scenario's starts)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

from flight.errors import UsageError
from flight.scenario import Scenario, load_scenario
from flight.sim import POLICIES, Evaluation, evaluate, simulate_run


class Progress:
    """Progress on stderr. On a terminal: a bar, shown only once the work has taken more than a
    moment. Otherwise (a log, CI): one line when the stage is done, never carriage returns."""

    def __init__(self, label: str, stream: TextIO | None = None) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.t0 = time.perf_counter()
        self.shown = False
        isatty = getattr(self.stream, "isatty", None)
        self.terminal = bool(isatty()) if callable(isatty) else False

    def __call__(self, done: int, total: int) -> None:
        if not self.terminal:
            if done >= total:
                elapsed = time.perf_counter() - self.t0
                print(f"{self.label}: {done}/{total} runs in {elapsed:.1f} s", file=self.stream,
                      flush=True)
            return
        if not self.shown and time.perf_counter() - self.t0 < 0.5:
            return
        self.shown = True
        width = 30
        filled = int(width * done / max(total, 1))
        bar = "#" * filled + "." * (width - filled)
        end = "\n" if done >= total else ""
        print(f"\r{self.label} [{bar}] {done}/{total}", end=end, file=self.stream, flush=True)


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def _non_negative_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return v


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="flight", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    s = sub.add_parser(
        "simulate",
        help="reproduce the paper's evaluation in the kinematic swarm simulator",
        description="Reproduce the paper's simulation: 8 drones, d_r = 0.12 m, a 6 m square "
        "area, 1 m/s, random starts and destinations, heights 3 m to 7 m, 10 runs.",
    )
    s.add_argument(
        "--scenario", type=Path, help="scenario TOML (camera, area, planner, sim, drones)"
    )
    s.add_argument("--drones", type=_positive_int, help="drones per run (default 8)")
    s.add_argument("--runs", type=_positive_int, default=10, help="runs (default 10)")
    s.add_argument("--seed", type=int, default=0, help="seed of the first run; run k uses seed+k")
    s.add_argument(
        "--policy",
        choices=POLICIES,
        default="paper",
        help="paper: the positioning algorithm; straight: no avoidance (baseline)",
    )
    s.add_argument("--dt", type=_positive_float, help="time step in seconds (default 0.05)")
    s.add_argument("--speed", type=_positive_float, help="cruise speed m/s (default 1)")
    s.add_argument("--wait-timeout", type=_positive_float, help="wait timeout s (default 3)")
    s.add_argument("--max-time", type=_positive_float, help="time limit per run s (default 120)")
    s.add_argument(
        "--gnss-bias",
        type=_non_negative_float,
        metavar="SIGMA_M",
        help="GNSS error on the shared positions: a Gauss-Markov bias of this 1-sigma per "
        "horizontal axis (vertical: half of it; time constant --gnss-tau, default 60 s). "
        "Overlaps are judged on the true positions",
    )
    s.add_argument(
        "--gnss-tau", type=_positive_float, metavar="S",
        help="time constant of the GNSS bias in seconds (default 60)",
    )
    s.add_argument(
        "--share-uncertainty",
        action="store_true",
        help="drones share their GNSS sigma and the planner widens their no-entry areas by it",
    )
    s.add_argument(
        "--camera-feedback",
        action="store_true",
        help="correct the shared positions with the camera's measurements (pixel noise, "
        "latency, missed frames; scenario [sim] camera_* keys) fused with GNSS",
    )
    s.add_argument("--json", type=Path, dest="json_path", help="write the metrics as JSON here")
    s.add_argument("--plots", type=Path, help="write PNG figures into this folder")
    s.add_argument(
        "--no-baseline",
        action="store_true",
        help="do not also run the straight baseline for the comparison table",
    )

    from flight import _run_cli  # the runner's options live beside the runner

    _run_cli.add_run_parser(sub)
    _run_cli.add_demo_parser(sub)
    _run_cli.add_camera_pose_parser(sub)
    from flight import field_report

    field_report.add_parser(sub)
    from flight import _sitl_up

    _sitl_up.add_parser(sub)
    return parser


def _scenario_for(args: argparse.Namespace) -> Scenario:
    scenario = load_scenario(args.scenario) if args.scenario else Scenario()
    planner = scenario.planner
    sim = scenario.sim
    if args.speed is not None:
        planner = dataclasses.replace(planner, speed_mps=args.speed)
    if args.wait_timeout is not None:
        planner = dataclasses.replace(planner, wait_timeout_s=args.wait_timeout)
    if args.dt is not None:
        sim = dataclasses.replace(sim, dt_s=args.dt)
    if args.drones is not None:
        if scenario.drones:
            raise UsageError(
                f"--drones {args.drones} contradicts the scenario's {len(scenario.drones)} fixed "
                "drones; leave one of them out"
            )
        sim = dataclasses.replace(sim, drones=args.drones)
    if args.max_time is not None:
        sim = dataclasses.replace(sim, max_time_s=args.max_time)
    if args.gnss_bias is not None:
        sim = dataclasses.replace(sim, gnss_bias_h_m=args.gnss_bias, gnss_bias_v_m=None)
    if args.gnss_tau is not None:
        sim = dataclasses.replace(sim, gnss_tau_s=args.gnss_tau)
    if args.share_uncertainty:
        sim = dataclasses.replace(sim, share_uncertainty=True)
    if args.camera_feedback:
        sim = dataclasses.replace(sim, camera_feedback=True)
    return dataclasses.replace(scenario, planner=planner, sim=sim).validate()


def cmd_simulate(args: argparse.Namespace) -> int:
    from flight.report import comparison_table, write_plots

    scenario = _scenario_for(args)
    main = evaluate(
        scenario, args.runs, args.seed, args.policy, progress=Progress(f"simulate ({args.policy})")
    )
    baseline: Evaluation | None = None
    if args.policy == "paper" and not args.no_baseline:
        baseline = evaluate(
            scenario, args.runs, args.seed, "straight", progress=Progress("simulate (straight)")
        )
    summary = main.summary()
    n = summary["drones"]
    print(
        f"{summary['runs']} runs of {n} drones, policy {args.policy}, seeds "
        f"{args.seed}..{args.seed + args.runs - 1}, {summary['sim_seconds']:.1f} s simulated in "
        f"{summary['wall_seconds']:.2f} s"
    )
    print(comparison_table(summary, baseline.summary() if baseline else None))
    if "image_error_px_max" in summary:
        camera = summary.get("camera_fraction")
        assert camera is None or isinstance(camera, float)
        print(
            f"shared positions off the truth in the image by {summary['image_error_px_median']:.1f}"
            f" px (median of each drone's worst), {summary['image_error_px_max']:.1f} px at most"
            + (f"; the camera corrected {100 * camera:.1f} % of them" if camera is not None
               else "")
            + f"; {summary['held_uncertain']} drones ended holding, position too uncertain"
        )
    if args.json_path:
        out = dict(summary)
        if baseline is not None:
            out["baseline"] = {
                k: v
                for k, v in baseline.summary().items()
                if k not in ("added_distance_m", "wait_time_s")
            }
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
        print(f"metrics written to {args.json_path}")
    if args.plots:
        example = simulate_run(scenario, args.seed, args.policy, record=True)
        paths = write_plots(main, args.plots, scenario.camera, baseline, example)
        print(f"{len(paths)} figures written to {args.plots}/")
    return 0


# Options whose value may start with a minus sign (a coordinate): argparse would take
# "--dest -3,6,3" for an unknown option, so such values are glued on as "--dest=-3,6,3".
_SIGNED_VALUE_OPTIONS = ("--dest", "--camera")


def _glue_signed_values(argv: Sequence[str]) -> list[str]:
    out: list[str] = []
    it = iter(argv)
    for arg in it:
        if arg in _SIGNED_VALUE_OPTIONS:
            value = next(it, None)
            if value is None:
                out.append(arg)
            elif value.startswith("-") and value[1:2].isdigit() or value.startswith("-."):
                out.append(f"{arg}={value}")
            else:
                out.extend([arg, value])
        else:
            out.append(arg)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(_glue_signed_values(sys.argv[1:] if argv is None else argv))
    try:
        if args.command == "simulate":
            return cmd_simulate(args)
        if args.command == "report":
            from flight.field_report import cmd_report

            return cmd_report(args)
        if args.command == "sitl-up":
            from flight._sitl_up import cmd_sitl_up

            return cmd_sitl_up(args)
        from flight import _run_cli

        return _run_cli.dispatch(args)
    except UsageError as e:
        print(f"flight {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"flight {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
