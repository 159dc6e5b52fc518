"""``python -m sitl up --drones N [--px4-dir DIR] ...`` / ``down`` / ``sim`` (foreground)."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from sitl import launch
from sitl._model import Geodetic
from sitl._px4 import PX4_DIR_ENV, Px4NotFound
from sitl.vehicle_sim import PX4_LOCAL_PORT_BASE, PX4_REMOTE_PORT_BASE, parse_start


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sitl",
        description="Headless vehicles to fly against: real PX4 SITL (SIH) where a PX4 build "
        "is given, else the built-in PX4-compatible simulator.",
    )
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser(
        "sim", help="run the built-in simulator in the foreground (see sim --help)", add_help=False
    )
    up = sub.add_parser("up", help="start N vehicles in the background and wait until ready")
    up.add_argument("--drones", type=int, help="number of vehicles (1 to 64)")
    up.add_argument(
        "--scenario",
        type=Path,
        help="scenario TOML: each vehicle spawns on the ground below a drone's start (the "
        "scenario's fixed drones, or random ones drawn from --seed as flight simulate does)",
    )
    up.add_argument("--seed", type=int, default=0, help="with --scenario: seed of random drones")
    up.add_argument(
        "--px4-dir",
        default=None,
        help=f"PX4 build folder holding bin/px4 (default ${PX4_DIR_ENV}; "
        "without either, the built-in simulator runs)",
    )
    up.add_argument(
        "--starts",
        nargs="+",
        metavar="LAT,LON,ALT",
        help="start position of each vehicle (ground, metres AMSL); default a line 3 m apart",
    )
    up.add_argument("--truth", type=Path, help="built-in simulator: write ground truth here")
    up.add_argument("--speed", type=float, default=None, help="simulation speed factor")
    up.add_argument("--run-dir", type=Path, default=None, help="state and logs (default out/sitl)")
    up.add_argument("--ready-timeout", type=float, default=None, help="seconds (default 30/60)")
    up.add_argument("--gcs", action="store_true", help="built-in: also serve QGC on 14550")
    up.add_argument("--no-noise", action="store_true", help="built-in: exact vehicles")
    up.add_argument(
        "--gnss-bias",
        type=float,
        default=0.0,
        metavar="SIGMA_M",
        help="built-in: reported positions biased like a GNSS receiver of this 1-sigma per "
        "horizontal axis (vertical half, 60 s), the truth true (default 0: none)",
    )
    up.add_argument(
        "--ready-delay",
        type=float,
        default=5.0,
        help="built-in: simulated seconds from boot to ready-to-arm (default 5, like PX4)",
    )
    up.add_argument(
        "--local-port-base",
        type=int,
        default=PX4_LOCAL_PORT_BASE,
        help="built-in: instance k binds this+k (default 14580, as PX4)",
    )
    up.add_argument(
        "--remote-port-base",
        type=int,
        default=PX4_REMOTE_PORT_BASE,
        help="built-in: instance k sends to this+k (default 14540, as PX4)",
    )
    status = sub.add_parser("status", help="list what `up` started and whether it still runs")
    status.add_argument("--run-dir", type=Path, default=None)
    down = sub.add_parser("down", help="stop the vehicles `up` started")
    down.add_argument("--run-dir", type=Path, default=None)
    down.add_argument("--grace", type=float, default=10.0, help="seconds before SIGKILL")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["sim"]:
        # The simulator in the foreground (what `up` runs in the background).
        from sitl.vehicle_sim import main as sim_main

        return sim_main(argv[1:])
    args = _parser().parse_args(argv)
    try:
        if args.command == "up":
            return _up(args)
        if args.command == "status":
            return _status(args)
        return _down(args)
    except (launch.LaunchError, Px4NotFound, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _scenario_starts(path: Path, seed: int, drones: int | None) -> list[Geodetic]:
    """Spawn points below a scenario's drones (the entry point may use flight; sitl's modules
    below it do not)."""
    import numpy as np

    from flight.frames import CameraFrame
    from flight.scenario import ScenarioError, load_scenario, random_drones

    try:
        scenario = load_scenario(path)
        specs = scenario.drones or random_drones(
            scenario, drones or scenario.sim.drones, np.random.default_rng(seed)
        )
    except ScenarioError as exc:
        raise ValueError(str(exc)) from None
    if drones is not None and drones != len(specs):
        raise ValueError(
            f"--drones {drones} contradicts the scenario's {len(specs)} drones; give one of them"
        )
    frame = CameraFrame(scenario.geodetic)
    ground = scenario.geodetic.alt_amsl_m - scenario.camera.pose.height_m
    return [Geodetic(*frame.ground_below(d.start, ground)) for d in specs]


def _up(args: argparse.Namespace) -> int:
    if args.scenario is not None and args.starts:
        raise ValueError("give --scenario or --starts, not both")
    if args.scenario is not None:
        spawn = _scenario_starts(args.scenario, args.seed, args.drones)
        args.drones = len(spawn)
        starts: list[Geodetic] | None = spawn
    else:
        if args.drones is None:
            raise ValueError("give --drones N (or --scenario FILE)")
        starts = [parse_start(s) for s in args.starts] if args.starts else None
    px4_dir = args.px4_dir if args.px4_dir is not None else os.environ.get(PX4_DIR_ENV) or None
    if px4_dir is not None:
        if args.truth is not None:
            raise ValueError("--truth needs the built-in simulator: PX4 keeps its own truth")
        state, warnings = launch.up_px4(
            args.drones,
            px4_dir=px4_dir,
            starts=starts,
            run_dir=args.run_dir,
            speed=args.speed,
            ready_timeout_s=args.ready_timeout or 60.0,
        )
    else:
        state, warnings = launch.up_builtin(
            args.drones,
            starts=starts,
            run_dir=args.run_dir,
            speed=args.speed if args.speed is not None else 1.0,
            truth=args.truth,
            local_port_base=args.local_port_base,
            remote_port_base=args.remote_port_base,
            gcs=args.gcs,
            noise=not args.no_noise,
            gnss_bias_m=args.gnss_bias,
            ready_delay_s=args.ready_delay,
            ready_timeout_s=args.ready_timeout or 30.0,
        )
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    what = "PX4 SITL" if state.backend == "px4" else "built-in simulator"
    print(f"{state.drones} vehicles up ({what}), ready to arm:")
    for ep in state.endpoints:
        print(f"  drone {ep.sys_id}: {ep.url}")
    if state.truth:
        print(f"ground truth: {state.truth}")
    print(
        "stop them with: python -m sitl down"
        + (f" --run-dir {args.run_dir}" if args.run_dir else "")
    )
    return 0


def _status(args: argparse.Namespace) -> int:
    state = launch.read_state(args.run_dir or launch.default_run_dir())
    if state is None:
        print("nothing running (no state file)")
        return 1
    print(f"{state.backend} swarm of {state.drones}:")
    running = 0
    for rec in state.processes:
        alive = launch.process_start_ticks(rec.pid) == rec.start_ticks
        running += alive
        print(f"  {rec.role} (pid {rec.pid}): {'running' if alive else 'gone'}")
    for ep in state.endpoints:
        print(f"  drone {ep.sys_id}: {ep.url}")
    return 0 if running == len(state.processes) else 1


def _down(args: argparse.Namespace) -> int:
    report = launch.down(args.run_dir, grace_s=args.grace)
    lines = report.lines()
    if not lines:
        print("nothing to stop")
    for line in lines:
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
