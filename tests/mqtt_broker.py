"""A real Mosquitto broker for tests and benchmarks, on a free loopback port.

The launcher is ``flight._mosquitto.MosquittoBroker`` (the one ``flight demo`` uses too). The
``mosquitto`` fixture gives a test a fresh anonymous broker; the
``mosquitto_factory`` fixture starts brokers with a configuration of the test's own (the ACL
test runs docs/mqtt.md's configuration). Registered for the whole suite in tests/conftest.py.

Mosquitto is a required part of the project (scripts/setup.sh installs it): when it is missing
the tests fail with a message saying so, they do not skip.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

import pytest

from flight._mosquitto import MosquittoBroker, find_mosquitto, free_port

__all__ = ["BrokerFactory", "MosquittoBroker", "find_mosquitto", "free_port"]

BrokerFactory = Callable[..., MosquittoBroker]


@pytest.fixture
def mosquitto_factory(
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[BrokerFactory]:
    """Start brokers with a configuration of the test's own; all are stopped afterwards.

    Call it as ``mosquitto_factory(config="...", start=True)``; extra keywords go to
    :class:`MosquittoBroker`.
    """
    brokers: list[MosquittoBroker] = []

    def make(*, start: bool = True, **kwargs: object) -> MosquittoBroker:
        broker = MosquittoBroker(tmp_path_factory.mktemp("mosquitto"), **kwargs)  # type: ignore[arg-type]
        brokers.append(broker)
        if start:
            broker.start()
        return broker

    yield make
    for broker in brokers:
        with contextlib.suppress(Exception):
            broker.stop()


@pytest.fixture
def mosquitto(mosquitto_factory: BrokerFactory) -> MosquittoBroker:
    """A fresh anonymous Mosquitto on a free loopback port, stopped after the test."""
    return mosquitto_factory()
