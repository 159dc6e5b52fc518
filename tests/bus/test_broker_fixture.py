"""The Mosquitto helper itself: what the other tests rely on."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from tests.mqtt_broker import MosquittoBroker, free_port


def accepts(broker: MosquittoBroker) -> bool:
    try:
        with socket.create_connection((broker.host, broker.port), timeout=1.0):
            return True
    except OSError:
        return False


def test_stop_kill_and_start_keep_the_port(mosquitto: MosquittoBroker) -> None:
    port = mosquitto.port
    assert accepts(mosquitto)
    mosquitto.kill()
    assert not mosquitto.running and not accepts(mosquitto)
    mosquitto.start()
    assert mosquitto.port == port and accepts(mosquitto)
    mosquitto.stop()
    assert not accepts(mosquitto)
    mosquitto.restart()
    assert mosquitto.port == port and accepts(mosquitto)


def test_a_taken_port_on_restart_is_reported_with_the_log(tmp_path: Path) -> None:
    broker = MosquittoBroker(tmp_path)
    broker.start()
    broker.stop()
    with socket.socket() as squatter:
        squatter.bind((broker.host, broker.port))
        squatter.listen()
        with pytest.raises(RuntimeError, match=f"did not start on 127.0.0.1:{broker.port}") as info:
            broker.start(timeout_s=1.0, port_wait_s=0.5)
    assert "Address already in use" in str(info.value)


def test_a_fixed_port_is_used(tmp_path: Path) -> None:
    port = free_port()
    with MosquittoBroker(tmp_path, port=port) as broker:
        assert broker.port == port and accepts(broker)
        assert f"listener {port} 127.0.0.1" in broker.config_path.read_text()
