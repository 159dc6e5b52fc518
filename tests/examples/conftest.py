"""The LED fixtures (the firmware in simavr) for the examples that stream to it."""

from tests.led.conftest import firmware, uno

__all__ = ["firmware", "uno"]
