"""``mqtts://`` with ``--tls-ca`` against a Mosquitto TLS listener using a throw-away CA."""

from __future__ import annotations

import asyncio
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from flight import DroneState, Mode
from flight.bus import BrokerConfig, BrokerUnavailable, MqttStateBus
from tests.mqtt_broker import BrokerFactory, MosquittoBroker


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


@pytest.fixture
def tls_broker(mosquitto_factory: BrokerFactory, tmp_path: Path) -> tuple[MosquittoBroker, Path]:
    if shutil.which("openssl") is None:
        pytest.skip("openssl (the command) is not installed: cannot make test certificates")
    _openssl(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "ca.key",
        "-out",
        "ca.crt",
        "-days",
        "2",
        "-subj",
        "/CN=vlc test CA",
        cwd=tmp_path,
    )
    _openssl(
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "broker.key",
        "-out",
        "broker.csr",
        "-subj",
        "/CN=127.0.0.1",
        cwd=tmp_path,
    )
    (tmp_path / "san.ext").write_text("subjectAltName=IP:127.0.0.1\n")
    _openssl(
        "x509",
        "-req",
        "-in",
        "broker.csr",
        "-CA",
        "ca.crt",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-out",
        "broker.crt",
        "-days",
        "2",
        "-extfile",
        "san.ext",
        cwd=tmp_path,
    )
    broker = mosquitto_factory(
        config=(
            f"cafile {tmp_path / 'ca.crt'}\ncertfile {tmp_path / 'broker.crt'}\n"
            f"keyfile {tmp_path / 'broker.key'}\n"
            "allow_anonymous true\npersistence false\nset_tcp_nodelay true\n"
        )
    )
    return broker, tmp_path / "ca.crt"


async def test_states_are_exchanged_over_tls(tls_broker: tuple[MosquittoBroker, Path]) -> None:
    broker, ca = tls_broker
    config = BrokerConfig.from_url(f"mqtts://127.0.0.1:{broker.port}", tls_ca=ca)
    a = MqttStateBus.from_config(1, config)
    b = MqttStateBus.from_config(2, config)
    async with a, b:
        await a.wait_connected(10.0)
        await b.wait_connected(10.0)
        position = (1.0, 6.0, 3.0)
        await a.publish(
            DroneState(1, 0, time.time(), position, (0.0, 0.0, 0.0), position, Mode.HOLD)
        )
        deadline = time.monotonic() + 5.0
        while not b.peers() and time.monotonic() < deadline:
            await asyncio.sleep(0.01)
        assert [p.state.position for p in b.peers()] == [position]
        # Over TLS every packet goes through paho's own reader (no peeking at an SSL socket).
        assert b.read_counts[2] == 0


async def test_a_broker_certificate_from_an_unknown_ca_is_refused(
    tls_broker: tuple[MosquittoBroker, Path],
) -> None:
    broker, _ = tls_broker
    config = BrokerConfig.from_url(f"mqtts://127.0.0.1:{broker.port}")  # system CAs only
    bus = MqttStateBus.from_config(1, config)
    async with bus:
        with pytest.raises(BrokerUnavailable, match="certificate verify failed"):
            await bus.wait_connected(2.0)
