"""Broker settings as ``flight run`` takes them, checked before anything connects."""

from __future__ import annotations

import os
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path

from flight._wire import DEFAULT_SWARM, check_prefix, default_prefix

DEFAULT_PORTS = {"mqtt": 1883, "mqtts": 8883}


class BrokerConfigError(ValueError):
    """A broker option that cannot be used; the message names the value and what is allowed."""


@dataclass(frozen=True, slots=True)
class BrokerConfig:
    """Where and how to reach the MQTT broker. ``password`` is never shown by ``repr``."""

    host: str
    port: int
    tls: bool = False
    username: str | None = None
    password: str | None = field(default=None, repr=False)
    tls_ca: Path | None = None
    prefix: str = default_prefix(DEFAULT_SWARM)

    @property
    def url(self) -> str:
        """The broker URL without credentials, for messages and logs."""
        scheme = "mqtts" if self.tls else "mqtt"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{scheme}://{host}:{self.port}"

    @classmethod
    def from_url(  # noqa: C901 - one check per option, each with its own error message
        cls,
        url: str,
        *,
        username: str | None = None,
        password_file: str | os.PathLike[str] | None = None,
        tls_ca: str | os.PathLike[str] | None = None,
        topic_prefix: str | None = None,
        swarm: str = DEFAULT_SWARM,
    ) -> BrokerConfig:
        """Check ``flight run``'s ``--broker``, ``--username``, ``--password-file``,
        ``--tls-ca`` and ``--topic-prefix``; raise :class:`BrokerConfigError` on the first bad one.

        ``url`` is ``mqtt://host[:port]`` (default port 1883) or ``mqtts://host[:port]``
        (TLS, default port 8883). A password inside the URL is refused: it would show in the
        process list; give it in a file. The password file holds the password on its first
        line.
        """
        if not isinstance(url, str) or not url:
            raise BrokerConfigError(
                f"broker URL must look like mqtt://HOST:PORT or mqtts://HOST:PORT, got {url!r}"
            )
        parts = urllib.parse.urlsplit(url)
        scheme = parts.scheme.lower()
        if scheme not in DEFAULT_PORTS:
            raise BrokerConfigError(
                f"broker URL {url!r} has scheme {parts.scheme + '://' if parts.scheme else 'none'}"
                "; allowed: mqtt:// or mqtts:// (TLS)"
            )
        try:
            port = parts.port
        except ValueError:
            raise BrokerConfigError(
                f"broker URL {url!r} has a bad port; allowed: an integer from 1 to 65535"
            ) from None
        if port is None:
            port = DEFAULT_PORTS[scheme]
        if not 1 <= port <= 65535:
            raise BrokerConfigError(
                f"broker URL {url!r} has port {port}; allowed: an integer from 1 to 65535"
            )
        host = parts.hostname
        if not host:
            raise BrokerConfigError(f"broker URL {url!r} has no host name")
        if parts.path not in ("", "/") or parts.query or parts.fragment:
            raise BrokerConfigError(
                f"broker URL {url!r} may not carry a path, query or fragment; the topic prefix "
                "is given with --topic-prefix"
            )
        if parts.password is not None:
            raise BrokerConfigError(
                f"broker URL for {host} holds a password, which would show in the process "
                "list; put it in a file and give --password-file"
            )
        if parts.username is not None:
            url_user = urllib.parse.unquote(parts.username)
            if username is not None and username != url_user:
                raise BrokerConfigError(
                    f"user {url_user!r} in the broker URL differs from --username {username!r}"
                )
            username = url_user
        if username is not None and not username:
            raise BrokerConfigError("--username may not be empty")

        password: str | None = None
        if password_file is not None:
            if username is None:
                raise BrokerConfigError(
                    "--password-file needs a user name (--username or mqtt://USER@HOST)"
                )
            password = _read_password(Path(password_file))

        ca_path: Path | None = None
        if tls_ca is not None:
            if scheme != "mqtts":
                raise BrokerConfigError(
                    f"--tls-ca {os.fspath(tls_ca)!r} given for the plain broker URL {url!r}; "
                    "use mqtts:// for TLS"
                )
            ca_path = Path(tls_ca)
            try:
                with ca_path.open("rb") as handle:
                    head = handle.read(4096)
            except OSError as exc:
                raise BrokerConfigError(
                    f"cannot read the TLS CA file {os.fspath(ca_path)!r}: {exc.strerror}"
                ) from None
            if b"-----BEGIN CERTIFICATE-----" not in head:
                raise BrokerConfigError(
                    f"TLS CA file {os.fspath(ca_path)!r} holds no PEM certificate "
                    "(-----BEGIN CERTIFICATE-----)"
                )

        try:
            prefix = default_prefix(swarm) if topic_prefix is None else check_prefix(topic_prefix)
        except ValueError as exc:
            raise BrokerConfigError(str(exc)) from None
        return cls(
            host=host,
            port=port,
            tls=scheme == "mqtts",
            username=username,
            password=password,
            tls_ca=ca_path,
            prefix=prefix,
        )


def _read_password(path: Path) -> str:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise BrokerConfigError(
            f"cannot read the password file {os.fspath(path)!r}: {exc.strerror}"
        ) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise BrokerConfigError(f"password file {os.fspath(path)!r} is not UTF-8 text") from None
    lines = text.splitlines()
    password = lines[0] if lines else ""
    if not password:
        raise BrokerConfigError(f"password file {os.fspath(path)!r} is empty")
    return password
