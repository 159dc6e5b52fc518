"""``flight sitl-up --scenario FILE``: one SITL vehicle on the ground below each scenario drone.

The scenario is flight's, so this lives here and not in ``sitl``, which sits below flight: it
turns the drones' camera-frame starts into ground positions and hands them to ``python -m sitl
up``'s own launch (:func:`sitl.__main__.run_up`), with every other option of ``up``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from flight.errors import UsageError
from flight.frames import CameraFrame
from flight.scenario import load_scenario, random_drones
from sitl import Geodetic
from sitl.__main__ import add_up_arguments, run_up

__all__ = ["add_parser", "cmd_sitl_up", "scenario_starts"]


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "sitl-up",
        help="start one SITL vehicle below each drone of a scenario (python -m sitl up's options)",
        description="Start one headless vehicle (PX4 SITL with --px4-dir or $PX4_DIR, else the "
        "built-in simulator) on the ground straight below each drone's start in a scenario, "
        "and wait until they are ready to arm. The other options are those of python -m sitl up; "
        "stop them with python -m sitl down.",
    )
    p.add_argument(
        "--scenario",
        type=Path,
        required=True,
        help="scenario TOML: its fixed drones, or random ones drawn from --seed as flight "
        "simulate does",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of random drones (default 0)")
    add_up_arguments(p)


def scenario_starts(path: Path, seed: int, drones: int | None) -> list[Geodetic]:
    """The spawn points on flat ground below a scenario's drones, in drone order.

    ``drones`` is the number of random drones for a scenario without fixed ones (default its
    ``[sim] drones``); for one with fixed drones it must be their number or ``None``."""
    scenario = load_scenario(path)
    specs = scenario.drones or random_drones(
        scenario, drones or scenario.sim.drones, np.random.default_rng(seed)
    )
    if drones is not None and drones != len(specs):
        raise UsageError(
            f"--drones {drones} contradicts the scenario's {len(specs)} drones; give one of them"
        )
    frame = CameraFrame(scenario.geodetic)
    # The ground is level with the camera's foot: the camera stands height_m above it.
    ground = scenario.geodetic.alt_amsl_m - scenario.camera.pose.height_m
    return [Geodetic(*frame.ground_below(d.start, ground)) for d in specs]


def cmd_sitl_up(args: argparse.Namespace) -> int:
    if args.starts:
        raise UsageError("--starts contradicts --scenario: the starts come from the scenario")
    return run_up(args, scenario_starts(args.scenario, args.seed, args.drones))
