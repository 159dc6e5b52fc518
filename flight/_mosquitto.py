"""Debian's Mosquitto broker on a loopback port: the one launcher of ``flight demo``, the tests
(tests/mqtt_broker.py's fixtures) and the benchmarks.

:class:`MosquittoBroker` writes a configuration, starts ``mosquitto`` in the foreground, waits
until it says it runs and accepts TCP connections, and can stop, kill, pause and restart it on
the same port. :func:`find_mosquitto` raises :class:`~flight.errors.UsageError` naming the fix
when Mosquitto is not installed.
"""

from __future__ import annotations

import os
import pwd
import re
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from flight.errors import UsageError

_MOSQUITTO_PLACES = ("/usr/sbin", "/usr/local/sbin", "/sbin")


def find_mosquitto() -> str:
    """Path of Debian's ``mosquitto`` (on PATH or in /usr/sbin); UsageError naming the fix."""
    found = shutil.which("mosquitto")
    if found:
        return found
    for folder in _MOSQUITTO_PLACES:
        candidate = Path(folder, "mosquitto")
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return str(candidate)
    raise UsageError(
        "the Mosquitto broker is not installed (no 'mosquitto' on PATH nor in /usr/sbin): "
        "install it (apt-get install mosquitto) or give --broker mqtt://HOST:PORT"
    )


_RUNNING = re.compile(rb"mosquitto version \S+ running")


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        port: int = sock.getsockname()[1]
        return port


class MosquittoBroker:
    """One ``mosquitto`` process on ``host:port`` with its config and log under ``workdir``.

    ``config`` is the body of mosquitto.conf without a ``listener`` line; the helper adds the
    listener, logging to a file, and (when run as root) ``user root`` so that Mosquitto keeps
    the right to read files the test wrote. Default body: anonymous access, no persistence.
    """

    def __init__(
        self,
        workdir: Path,
        *,
        config: str = "allow_anonymous true\npersistence false\nset_tcp_nodelay true\n",
        host: str = "127.0.0.1",
        port: int | None = None,
        verbose: bool = True,
        log_path: Path | None = None,
        new_session: bool = False,
    ) -> None:
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.host = host
        self._fixed_port = port is not None
        self.port = port if port is not None else free_port(host)
        self._body = config
        # Debug logging shows every PUBLISH (and every ACL denial, which tests look for);
        # at swarm rates it costs the broker more than forwarding does, so benchmarks turn
        # it off.
        self._log_types = ["all"] if verbose else ["error", "warning", "notice", "information"]
        self.config_path = self.workdir / "mosquitto.conf"
        self.log_path = log_path if log_path is not None else self.workdir / "mosquitto.log"
        self._new_session = new_session
        self._process: subprocess.Popen[bytes] | None = None
        self._log_handle: Any = None

    @property
    def url(self) -> str:
        return f"mqtt://{self.host}:{self.port}"

    @property
    def running(self) -> bool:
        return self._process is not None and self._process.poll() is None

    @property
    def pid(self) -> int | None:
        return None if self._process is None else self._process.pid

    def log(self) -> str:
        """Everything Mosquitto logged so far (all starts of this broker)."""
        try:
            return self.log_path.read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def _write_config(self) -> None:
        lines = [f"listener {self.port} {self.host}"]
        if os.geteuid() == 0:
            # Run as root, Mosquitto 2 switches to the 'mosquitto' user, which cannot read
            # the password and ACL files a test wrote (mode 0600, owned by root).
            lines.append("user root")
        else:
            lines.append(f"user {pwd.getpwuid(os.geteuid()).pw_name}")
        lines += ["log_dest stderr", "connection_messages true"]
        lines += [f"log_type {kind}" for kind in self._log_types]
        self.config_path.write_text("\n".join(lines) + "\n" + self._body)

    def start(self, timeout_s: float = 10.0, *, port_wait_s: float = 5.0) -> None:
        """Start Mosquitto and return once it accepts connections.

        The first start may move to another free port if the one probed was taken meanwhile;
        every later start (after :meth:`stop` or :meth:`kill`) keeps the port, retrying while
        the old socket is still being released, for up to ``port_wait_s``.
        """
        if self.running:
            raise RuntimeError(f"mosquitto is already running on port {self.port}")
        binary = find_mosquitto()
        give_up_at = time.monotonic() + port_wait_s
        while True:
            self._write_config()
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            log_offset = self.log_path.stat().st_size if self.log_path.exists() else 0
            self._log_handle = self.log_path.open("ab")
            self._process = subprocess.Popen(
                [binary, "-c", str(self.config_path)],
                stdin=subprocess.DEVNULL,
                stdout=self._log_handle,
                stderr=subprocess.STDOUT,
                start_new_session=self._new_session,
            )
            if self._wait_listening(timeout_s, log_offset):
                # Clients know this port now: a later start (after stop or kill) must reuse it.
                self._fixed_port = True
                return
            self._reap()
            with self.log_path.open("rb") as handle:
                handle.seek(log_offset)
                in_use = b"Address already in use" in handle.read()
            if not in_use or time.monotonic() > give_up_at:
                break
            if self._fixed_port:
                time.sleep(0.2)  # wait for whoever holds the port to let it go
            else:
                # Someone took the free port between our probe and Mosquitto's bind.
                self.port = free_port(self.host)
        raise RuntimeError(
            f"mosquitto did not start on {self.host}:{self.port}; its log:\n{self.log()}"
        )

    def _wait_listening(self, timeout_s: float, log_offset: int) -> bool:
        # Mosquitto's own word that it runs (logged once every listener is open), then a
        # connection: a connection alone could be accepted by another program holding the
        # port, and "Opening ... listen socket" is logged before the bind that may fail.
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._process is None or self._process.poll() is not None:
                return False
            with self.log_path.open("rb") as handle:
                handle.seek(log_offset)
                said_so = _RUNNING.search(handle.read()) is not None
            if said_so:
                try:
                    with socket.create_connection((self.host, self.port), timeout=0.2):
                        return True
                except OSError:
                    pass
            time.sleep(0.02)
        return False

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop Mosquitto as an operator would (SIGTERM: it closes every connection)."""
        self._signal(signal.SIGTERM, timeout_s)

    def kill(self) -> None:
        """Kill Mosquitto outright (SIGKILL), as a crash or a power cut of the broker."""
        self._signal(signal.SIGKILL, 5.0)

    def pause(self) -> None:
        """Freeze Mosquitto (SIGSTOP): sockets stay open, nothing is answered, as a hung broker
        or a link that silently stopped carrying packets."""
        if self._process is None or not self.running:
            raise RuntimeError("mosquitto is not running")
        self._process.send_signal(signal.SIGSTOP)

    def resume(self) -> None:
        """Undo :meth:`pause` (SIGCONT)."""
        if self._process is None:
            raise RuntimeError("mosquitto is not running")
        self._process.send_signal(signal.SIGCONT)

    def restart(self, timeout_s: float = 10.0) -> None:
        """Stop (if running) and start again on the same port."""
        self.stop()
        self.start(timeout_s)

    def _signal(self, signum: signal.Signals, timeout_s: float) -> None:
        process = self._process
        if process is None:
            return
        if process.poll() is None:
            process.send_signal(signal.SIGCONT)  # a paused broker cannot act on SIGTERM
            process.send_signal(signum)
            try:
                process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(5.0)
        self._reap()

    def _reap(self) -> None:
        if self._process is not None and self._process.poll() is None:
            self._process.kill()
            self._process.wait(5.0)
        self._process = None
        if self._log_handle is not None:
            self._log_handle.close()
            self._log_handle = None

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
