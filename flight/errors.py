"""The error a command line reports as its user's mistake (exit status 2)."""

from __future__ import annotations

__all__ = ["UsageError"]


class UsageError(ValueError):
    """A command or call used in a way that cannot work (a bad or contradictory option, a
    missing tool such as the Mosquitto broker), with what was wrong and what is allowed.
    :class:`flight.scenario.ScenarioError` is the kind for a scenario that cannot be used."""
