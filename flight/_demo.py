"""``flight demo``: the whole swarm in SITL (being written)."""

from __future__ import annotations

import argparse
import sys
from typing import Any


def add_parser(sub: Any) -> None:
    sub.add_parser("demo", help="the whole swarm in SITL: broker, vehicles, runners, report")


def cmd_demo(args: argparse.Namespace) -> int:
    print("flight demo: not available in this build yet", file=sys.stderr)
    return 2
