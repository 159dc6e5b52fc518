"""``python -m sitl up --drones N [--px4-dir DIR] ...`` / ``down`` / ``sim`` (foreground).

No scenario here: sitl sits below flight, so ``flight sitl-up --scenario FILE`` (flight's side)
turns a scenario's drones into starts and launches through :func:`add_up_arguments` and
:func:`run_up`.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from sitl import launch
from sitl._model import Geodetic
from sitl._px4 import PX4_DIR_ENV, Px4NotFound
from sitl.conventions import PX4_LOCAL_PORT_BASE, PX4_REMOTE_PORT_BASE
from sitl.vehicle_sim import parse_start

# What bad options or the machine can make `up`, `status` or `down` fail with (exit 2).
_CLI_ERRORS = (launch.LaunchError, Px4NotFound, ValueError, OSError)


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
    add_up_arguments(up)
    status = sub.add_parser("status", help="list what `up` started and whether it still runs")
    status.add_argument("--run-dir", type=Path, default=None)
    down = sub.add_parser("down", help="stop the vehicles `up` started")
    down.add_argument("--run-dir", type=Path, default=None)
    down.add_argument("--grace", type=float, default=10.0, help="seconds before SIGKILL")
    return p


def add_up_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``up``; ``flight sitl-up`` adds its scenario options to the same set."""
    p.add_argument("--drones", type=int, help="number of vehicles (1 to 64)")
    p.add_argument(
        "--px4-dir",
        default=None,
        help=f"PX4 build folder holding bin/px4 (default ${PX4_DIR_ENV}; "
        "without either, the built-in simulator runs)",
    )
    p.add_argument(
        "--starts",
        nargs="+",
        metavar="LAT,LON,ALT",
        help="start position of each vehicle (ground, metres AMSL); default a line 3 m apart",
    )
    p.add_argument("--truth", type=Path, help="built-in simulator: write ground truth here")
    p.add_argument("--speed", type=float, default=None, help="simulation speed factor")
    p.add_argument("--run-dir", type=Path, default=None, help="state and logs (default out/sitl)")
    p.add_argument("--ready-timeout", type=float, default=None, help="seconds (default 30/60)")
    p.add_argument("--gcs", action="store_true", help="built-in: also serve QGC on 14550")
    p.add_argument("--no-noise", action="store_true", help="built-in: exact vehicles")
    p.add_argument(
        "--gnss-bias",
        type=float,
        default=0.0,
        metavar="SIGMA_M",
        help="built-in: reported positions biased like a GNSS receiver of this 1-sigma per "
        "horizontal axis (vertical half, 60 s), the truth true (default 0: none)",
    )
    p.add_argument(
        "--ready-delay",
        type=float,
        default=5.0,
        help="built-in: simulated seconds from boot to ready-to-arm (default 5, like PX4)",
    )
    p.add_argument(
        "--local-port-base",
        type=int,
        default=PX4_LOCAL_PORT_BASE,
        help="built-in: instance k binds this+k (default 14580, as PX4)",
    )
    p.add_argument(
        "--remote-port-base",
        type=int,
        default=PX4_REMOTE_PORT_BASE,
        help="built-in: instance k sends to this+k (default 14540, as PX4)",
    )


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["sim"]:
        # The simulator in the foreground (what `up` runs in the background).
        from sitl.vehicle_sim import main as sim_main

        return sim_main(argv[1:])
    args = _parser().parse_args(argv)
    if args.command == "up":
        return run_up(args)
    try:
        if args.command == "status":
            return _status(args)
        return _down(args)
    except _CLI_ERRORS as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def run_up(args: argparse.Namespace, starts: Sequence[Geodetic] | None = None) -> int:
    """``up`` with the options of :func:`add_up_arguments`; ``starts`` (one per vehicle) stand
    for ``--starts`` when a caller already has them as positions. Exit status 2 on a bad option
    or a failed launch, with the reason on stderr."""
    try:
        return _up(args, starts)
    except _CLI_ERRORS as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _up(args: argparse.Namespace, given: Sequence[Geodetic] | None) -> int:
    if given is not None:
        if args.starts:
            raise ValueError("give the starts once: as positions or as --starts, not both")
        args.drones = len(given)
        starts: list[Geodetic] | None = list(given)
    else:
        if args.drones is None:
            raise ValueError(
                "give --drones N (or, for a scenario's drones, flight sitl-up --scenario FILE)"
            )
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
