"""Shared test configuration."""

pytest_plugins = ["tests.mqtt_broker"]  # the `mosquitto` fixtures: a real broker per test
