"""Shared helpers for the SITL tests: free ports, simulated swarms, a pymavlink client."""

from __future__ import annotations

import asyncio
import random
import socket
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sitl import Geodetic, InstanceSpec, SimSwarm, default_starts

ORIGIN = Geodetic(47.397742, 8.545594, 488.0)


def free_udp_ports(count: int) -> list[int]:
    """Ports no one holds right now (all bound at once so they differ)."""
    socks = []
    try:
        for _ in range(count):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def free_port_block(n: int) -> int:
    """A base port such that base..base+n-1 are free (UDP), away from PX4's ports."""
    for _ in range(200):
        base = random.randrange(30000, 60000 - n)
        socks = []
        try:
            for p in range(base, base + n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free block of UDP ports")


def specs_on_free_ports(count: int, starts: list[Geodetic] | None = None) -> list[InstanceSpec]:
    starts = starts or default_starts(count, ORIGIN)
    ports = free_udp_ports(2 * count)
    return [InstanceSpec(k, starts[k], ports[2 * k], ports[2 * k + 1]) for k in range(count)]


def url_of(spec: InstanceSpec) -> str:
    return f"udpin://127.0.0.1:{spec.remote_port}"


class WireClient(asyncio.DatagramProtocol):
    """A bare MAVLink peer (pymavlink) on the port a vehicle sends to."""

    def __init__(self, vehicle_port: int, sys_id: int = 245, comp_id: int = 190) -> None:
        self.vehicle = ("127.0.0.1", vehicle_port)
        self.mav = mavlink.MAVLink(None, srcSystem=sys_id, srcComponent=comp_id)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.messages: list[Any] = []
        self._new = asyncio.Event()
        self.transport: asyncio.DatagramTransport | None = None

    @classmethod
    async def open(cls, listen_port: int, vehicle_port: int) -> WireClient:
        loop = asyncio.get_running_loop()
        _, proto = await loop.create_datagram_endpoint(
            lambda: cls(vehicle_port), local_addr=("127.0.0.1", listen_port)
        )
        return proto

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: Any) -> None:
        for msg in self.rx.parse_buffer(data) or []:
            self.messages.append(msg)
        self._new.set()

    def send_raw(self, data: bytes) -> None:
        assert self.transport is not None
        self.transport.sendto(data, self.vehicle)

    def send(self, msg: Any) -> None:
        self.send_raw(msg.pack(self.mav))

    async def wait_for(
        self,
        kind: str,
        predicate: Callable[[Any], bool] = lambda m: True,
        timeout: float = 5.0,
        since: int | None = None,
    ) -> Any:
        """The first ``kind`` message matching ``predicate`` received after ``since``
        (an index from :meth:`mark`; default: from now on)."""
        seen = len(self.messages) if since is None else since
        async with asyncio.timeout(timeout):
            while True:
                for msg in self.messages[seen:]:
                    if msg.get_type() == kind and predicate(msg):
                        return msg
                seen = len(self.messages)
                self._new.clear()
                await self._new.wait()

    def mark(self) -> int:
        return len(self.messages)

    async def command(self, command: int, *params: float, target: int = 1) -> Any:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(target, 1, command, 0, *p))
        return await self.wait_for("COMMAND_ACK", lambda m: m.command == command)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


async def run_for(seconds: float, every: float, action: Callable[[], None]) -> None:
    """Call ``action`` every ``every`` seconds for ``seconds``."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        action()
        await asyncio.sleep(every)


async def started_swarm(specs: list[InstanceSpec], **kwargs: Any) -> SimSwarm:
    swarm = SimSwarm(specs, **kwargs)
    await swarm.start()
    return swarm


class CountingRelay(asyncio.DatagramProtocol):
    """A UDP relay between a MAVLink client and a simulated vehicle that counts, by type and
    arrival time, every message the vehicle sends through it.

    It listens where the vehicle sends (the vehicle's remote port); the client connects to
    :attr:`client_url` and everything it sends goes on to the vehicle's own port.
    """

    def __init__(self, vehicle_addr: tuple[str, int], client_port: int) -> None:
        self.vehicle_addr = vehicle_addr
        self.client_addr = ("127.0.0.1", client_port)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.arrivals: dict[str, list[float]] = {}
        self.transport: asyncio.DatagramTransport | None = None

    @classmethod
    async def open(cls, spec: InstanceSpec) -> CountingRelay:
        (client_port,) = free_udp_ports(1)
        loop = asyncio.get_running_loop()
        _, relay = await loop.create_datagram_endpoint(
            lambda: cls(("127.0.0.1", spec.local_port), client_port),
            local_addr=("127.0.0.1", spec.remote_port),
        )
        return relay

    @property
    def client_url(self) -> str:
        return f"udpin://127.0.0.1:{self.client_addr[1]}"

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: Any) -> None:
        assert self.transport is not None
        if addr == self.client_addr:
            self.transport.sendto(data, self.vehicle_addr)
            return
        now = time.monotonic()
        for msg in self.parser.parse_buffer(data) or []:
            self.arrivals.setdefault(msg.get_type(), []).append(now)
        self.transport.sendto(data, self.client_addr)

    def rate_hz(self, kind: str, since: float) -> float:
        """Messages of ``kind`` per second from ``since`` (monotonic) until now."""
        times = [t for t in self.arrivals.get(kind, []) if t >= since]
        return len(times) / (time.monotonic() - since)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
