"""Negative coordinates on the command line: ``--dest -3,6,3`` is a value, not an option."""

from __future__ import annotations

import subprocess
import sys

from flight.cli import _glue_signed_values


def test_a_negative_coordinate_is_glued_to_its_option() -> None:
    assert _glue_signed_values(["run", "--drone-id", "1", "--dest", "-3,6,3"]) == [
        "run",
        "--drone-id",
        "1",
        "--dest=-3,6,3",
    ]
    assert _glue_signed_values(["run", "--camera", "-35.1,139,40,90"]) == [
        "run",
        "--camera=-35.1,139,40,90",
    ]
    # An option after --dest stays an option; a positive value is left alone.
    assert _glue_signed_values(["run", "--dest", "3,5,4", "-v"]) == ["run", "--dest", "3,5,4", "-v"]
    assert _glue_signed_values(["run", "--dest", "--speed"]) == ["run", "--dest", "--speed"]


def test_flight_run_refuses_a_negative_depth_by_its_value_not_as_an_unknown_option() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "flight.cli", "run", "--drone-id", "1", "--dest", "-3,-6,3"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "behind the camera" in done.stderr and "y = -6" in done.stderr
