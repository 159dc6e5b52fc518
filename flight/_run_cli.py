"""Options and dispatch of ``flight run`` and ``flight demo`` (the mission runner's entry points).

Placeholder until the mission runner lands: the subcommands are registered so that ``flight``
shows them, and they refuse to run with a clear message.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any


def add_run_parser(sub: Any) -> None:
    sub.add_parser("run", help="fly one drone (mission runner; not yet available)")


def add_demo_parser(sub: Any) -> None:
    sub.add_parser("demo", help="the whole swarm in SITL (not yet available)")


def dispatch(args: argparse.Namespace) -> int:
    print(f"flight {args.command}: not available in this build yet", file=sys.stderr)
    return 2
