"""Shared test configuration."""

from __future__ import annotations

import pytest

pytest_plugins = ["tests.mqtt_broker"]  # the `mosquitto` fixtures: a real broker per test

# Tests that keep time with real processes (vehicles, runners, brokers, the AVR emulator,
# serial ptys, live streams) run one after another on one pytest-xdist worker
# (`-n 2 --dist loadgroup`, the README's test command), as they would without xdist: two
# flights at once on a two-core machine would each see the other's load. The pure tests
# (geometry, planning, encoding, detection) share the other worker and the time is saved there.
REALTIME = (
    "tests/runner/",
    "tests/flight_sitl/",
    "tests/sitl/",
    "tests/bus/",
    "tests/examples/",
    "tests/led/test_flight_led_port.py",
    "tests/led/test_firmware_emulated.py",
    "tests/led/test_driver.py",
    "tests/led/test_cli.py",
    "tests/edge/test_serve_stream.py",
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.nodeid.startswith(REALTIME):
            item.add_marker(pytest.mark.xdist_group("realtime"))
