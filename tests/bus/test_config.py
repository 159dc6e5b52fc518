"""``flight run``'s broker options, checked before anything connects."""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from flight.bus import BrokerConfig, BrokerConfigError, MqttStateBus
from flight.bus._mqtt import backoff_delay

PEM = "-----BEGIN CERTIFICATE-----\nMIIB\n-----END CERTIFICATE-----\n"


def test_plain_url_with_defaults() -> None:
    config = BrokerConfig.from_url("mqtt://broker.local")
    assert (config.host, config.port, config.tls) == ("broker.local", 1883, False)
    assert config.prefix == "vlc/default"
    assert config.url == "mqtt://broker.local:1883"


def test_tls_url_with_credentials(tmp_path: Path) -> None:
    password = tmp_path / "pw"
    password.write_text("s3cret\n")
    ca = tmp_path / "ca.pem"
    ca.write_text(PEM)
    config = BrokerConfig.from_url(
        "mqtts://10.0.0.2:8884",
        username="drone1",
        password_file=password,
        tls_ca=ca,
        topic_prefix="vlc/field-a",
    )
    assert (config.host, config.port, config.tls) == ("10.0.0.2", 8884, True)
    assert (config.username, config.password, config.tls_ca) == ("drone1", "s3cret", ca)
    assert config.prefix == "vlc/field-a"
    assert "s3cret" not in repr(config)
    bus = MqttStateBus.from_config(1, config)
    assert bus.describe() == "mqtts://10.0.0.2:8884"
    assert bus.state_topic == "vlc/field-a/drones/1/state"


def test_default_tls_port_and_user_in_url() -> None:
    config = BrokerConfig.from_url("mqtts://drone2@broker", swarm="blue")
    assert (config.port, config.username, config.prefix) == (8883, "drone2", "vlc/blue")


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("http://broker:1883", "scheme http://; allowed: mqtt:// or mqtts://"),
        ("broker:1883", "allowed: mqtt:// or mqtts://"),
        ("", "must look like mqtt://HOST:PORT"),
        ("mqtt://broker:port", "bad port; allowed: an integer from 1 to 65535"),
        ("mqtt://broker:70000", "bad port"),
        ("mqtt://broker:0", "port 0; allowed: an integer from 1 to 65535"),
        ("mqtt://:1883", "no host name"),
        ("mqtt://broker:1883/vlc", "may not carry a path"),
        ("mqtt://drone1:pw@broker", "--password-file"),
    ],
)
def test_bad_urls_are_refused_with_the_reason(url: str, message: str) -> None:
    with pytest.raises(BrokerConfigError, match=message.replace("+", r"\+").replace("(", r"\(")):
        BrokerConfig.from_url(url)


def test_unreadable_password_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope"
    with pytest.raises(BrokerConfigError, match=f"cannot read the password file '{missing}'"):
        BrokerConfig.from_url("mqtt://b", username="u", password_file=missing)


def test_empty_password_file(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.write_text("\n")
    with pytest.raises(BrokerConfigError, match="is empty"):
        BrokerConfig.from_url("mqtt://b", username="u", password_file=empty)


def test_password_without_user(tmp_path: Path) -> None:
    password = tmp_path / "pw"
    password.write_text("x")
    with pytest.raises(BrokerConfigError, match="needs a user name"):
        BrokerConfig.from_url("mqtt://b", password_file=password)


def test_conflicting_users() -> None:
    with pytest.raises(BrokerConfigError, match="differs from --username"):
        BrokerConfig.from_url("mqtt://a@b", username="c")


def test_ca_needs_tls_and_a_certificate(tmp_path: Path) -> None:
    ca = tmp_path / "ca.pem"
    ca.write_text(PEM)
    with pytest.raises(BrokerConfigError, match="use mqtts://"):
        BrokerConfig.from_url("mqtt://b", tls_ca=ca)
    with pytest.raises(BrokerConfigError, match="cannot read the TLS CA file"):
        BrokerConfig.from_url("mqtts://b", tls_ca=tmp_path / "missing.pem")
    junk = tmp_path / "junk.pem"
    junk.write_text("hello")
    with pytest.raises(BrokerConfigError, match="holds no PEM certificate"):
        BrokerConfig.from_url("mqtts://b", tls_ca=junk)


@pytest.mark.parametrize("prefix", ["vlc/+", "/vlc", "vlc/"])
def test_bad_topic_prefix(prefix: str) -> None:
    with pytest.raises(BrokerConfigError, match="topic prefix"):
        BrokerConfig.from_url("mqtt://b", topic_prefix=prefix)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"port": 0}, "port must be an integer from 1 to 65535"),
        ({"host": ""}, "host"),
        ({"password": "x"}, "needs a user name"),
        ({"keepalive_s": 0}, "keepalive_s"),
        ({"echo_timeout_s": float("nan")}, "echo_timeout_s"),
        ({"backoff_initial_s": 3.0, "backoff_max_s": 1.0}, "backoff_max_s"),
    ],
)
def test_bus_refuses_bad_settings(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        MqttStateBus(1, **kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize("drone_id", [0, 256, -1, True, "1"])
def test_bus_refuses_bad_drone_ids(drone_id: object) -> None:
    with pytest.raises(ValueError, match="drone id must be an integer from 1 to 255"):
        MqttStateBus(drone_id)  # type: ignore[arg-type]


def test_backoff_grows_is_capped_and_jittered() -> None:
    rng = random.Random(7)
    delays = [[backoff_delay(n, 0.1, 2.0, rng) for n in range(12)] for _ in range(50)]
    for run in delays:
        for attempt, delay in enumerate(run):
            ceiling = min(2.0, 0.1 * 2**attempt)
            assert ceiling / 2 <= delay <= ceiling
    # jitter: the same attempt does not wait the same time in every run
    assert len({round(run[8], 9) for run in delays}) > 1
