"""Publish-to-receive latency of the state bus through Mosquitto, N drones at 20 Hz.

    .venv/bin/python benchmarks/bus_latency.py --drones 8 --duration 10 --json out.json

Starts its own Mosquitto on a free loopback port (or uses ``--broker mqtt://HOST:PORT``), runs
N ``MqttStateBus`` instances, each publishing its state on a fixed 20 Hz schedule and receiving
all the others, and reports, over every (sender, receiver) pair after a warm-up second:

* latency (ms) from the sender's ``publish`` call to the receiver's acceptance of the state,
  p50 / p90 / p99 / max (the stamp is taken just before ``publish``; both ends share the
  machine's clock);
* delivery: states received / states that should have been received;
* how long a ``publish`` call took (it must never block the control loop);
* CPU used by the bus processes and by Mosquitto.

``--processes K`` spreads the drones over K processes (the real swarm runs one process per
drone); by default all share one process and one event loop, which is the harder case for
the loop and the easier one for the operating system's scheduler.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from flight import DroneState, Mode  # noqa: E402
from flight.bus import BrokerConfig, MqttStateBus  # noqa: E402

WARMUP_S = 1.0


def percentile(sorted_values: list[float], q: float) -> float:
    """Nearest-rank percentile of an already sorted list."""
    if not sorted_values:
        return math.nan
    rank = max(1, math.ceil(q / 100.0 * len(sorted_values)))
    return sorted_values[rank - 1]


async def run_drones(
    ids: list[int],
    config: BrokerConfig,
    rate_hz: float,
    duration_s: float,
    ready: Callable[[], Awaitable[float]],
) -> dict[str, Any]:
    """Fly the bus of each drone in ``ids`` (publish on schedule, receive everything).

    Once all are connected, ``ready()`` returns the common wall-clock start time.
    """
    latencies: list[float] = []
    measure_from = stop_at = math.inf

    def on_state(state: DroneState) -> None:
        if measure_from <= state.stamp <= stop_at:
            latencies.append(time.time() - state.stamp)

    buses = [MqttStateBus.from_config(i, config, on_state=on_state) for i in ids]
    publish_call_s: list[float] = []
    published = {i: 0 for i in ids}
    lateness: list[float] = []
    for bus in buses:
        await bus.start()
    for bus in buses:
        await bus.wait_connected(30.0)
    start_at = await ready()
    measure_from = start_at + WARMUP_S
    stop_at = start_at + WARMUP_S + duration_s

    async def fly(bus: MqttStateBus) -> None:
        period = 1.0 / rate_hz
        # Spread the drones' ticks over the period, as independent runners would be.
        tick = start_at + period * (bus.drone_id % 97) / 97.0
        seq = 0
        while tick < stop_at + 0.2:
            delay = tick - time.time()
            if delay > 0:
                await asyncio.sleep(delay)
            lateness.append(max(0.0, time.time() - tick))
            stamp = time.time()
            state = DroneState(
                bus.drone_id,
                seq,
                stamp,
                (0.1 * bus.drone_id, 5.0, 3.0),
                (0.0, 0.5, 0.0),
                (0.1 * bus.drone_id, 8.0, 3.0),
                Mode.CRUISE,
            )
            began = time.perf_counter()
            await bus.publish(state)
            publish_call_s.append(time.perf_counter() - began)
            if measure_from <= stamp <= stop_at:
                published[bus.drone_id] += 1
            seq += 1
            tick += period

    # CPU is measured over the measured seconds only, not over connecting and warming up.
    flights = [asyncio.ensure_future(fly(bus)) for bus in buses]
    await asyncio.sleep(max(0.0, measure_from - time.time()))
    usage_before = resource.getrusage(resource.RUSAGE_SELF)
    wall_before = time.monotonic()
    await asyncio.sleep(max(0.0, stop_at - time.time()))
    wall = time.monotonic() - wall_before
    usage_after = resource.getrusage(resource.RUSAGE_SELF)
    await asyncio.gather(*flights)
    await asyncio.sleep(0.3)  # let the last states arrive
    for bus in buses:
        await bus.close(leave=True)
    cpu_s = (usage_after.ru_utime - usage_before.ru_utime) + (
        usage_after.ru_stime - usage_before.ru_stime
    )
    return {
        "latencies_s": latencies,
        "published": published,
        "publish_call_max_s": max(publish_call_s, default=0.0),
        "tick_lateness_s": lateness,
        "cpu_s": cpu_s,
        "wall_s": wall,
        "replaced": sum(b.stats.publish_replaced for b in buses),
        "expired": sum(b.stats.publish_expired for b in buses),
        "dropped": sum(b.stats.dropped for b in buses),
        "disconnects": sum(b.stats.disconnects for b in buses),
    }


def proc_cpu_s(pid: int) -> float:
    """CPU seconds (user + system) of a process, from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = int(fields[11]) + int(fields[12])
    return ticks / os.sysconf("SC_CLK_TCK")


def worker_main(args: argparse.Namespace) -> None:
    """One of ``--processes``: says ``ready`` once connected, reads the start time back."""
    ids = [int(v) for v in args.worker_ids.split(",")]
    config = BrokerConfig.from_url(args.broker)

    async def ready() -> float:
        print("ready", flush=True)
        line = await asyncio.to_thread(sys.stdin.readline)
        return float(line)

    result = asyncio.run(run_drones(ids, config, args.rate, args.duration, ready))
    json.dump(result, sys.stdout)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--drones", type=int, default=8, help="number of drones (default 8)")
    parser.add_argument("--rate", type=float, default=20.0, help="publication rate, Hz")
    parser.add_argument("--duration", type=float, default=10.0, help="measured seconds")
    parser.add_argument("--processes", type=int, default=1, help="processes to spread over")
    parser.add_argument("--broker", help="use this broker (mqtt://HOST:PORT) instead of our own")
    parser.add_argument("--json", type=Path, help="also write the figures to this file")
    parser.add_argument("--worker-ids", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker_ids:
        worker_main(args)
        return
    if not 2 <= args.drones <= 255:
        parser.error(f"--drones must be from 2 to 255, got {args.drones}")
    if not 1 <= args.processes <= args.drones:
        parser.error(f"--processes must be from 1 to --drones, got {args.processes}")
    if not (math.isfinite(args.rate) and args.rate > 0):
        parser.error(f"--rate must be a positive number, got {args.rate}")

    broker = None
    if args.broker is None:
        from tests.mqtt_broker import MosquittoBroker

        broker = MosquittoBroker(Path(tempfile.mkdtemp(prefix="bus-latency-")), verbose=False)
        broker.start()
        url = broker.url
    else:
        url = args.broker
    try:
        figures = measure(args, url, broker.pid if broker else None)
    finally:
        if broker is not None:
            broker.stop()
    print_figures(figures)
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2) + "\n")


def measure(args: argparse.Namespace, url: str, broker_pid: int | None) -> dict[str, Any]:
    ids = list(range(1, args.drones + 1))
    groups = [ids[k :: args.processes] for k in range(args.processes)]
    broker_samples: list[float] = []

    def sample_broker(start_at: float) -> None:
        for at in (start_at + WARMUP_S, start_at + WARMUP_S + args.duration):
            time.sleep(max(0.0, at - time.time()))
            broker_samples.append(proc_cpu_s(broker_pid) if broker_pid else math.nan)

    def start() -> float:
        start_at = time.time() + 1.0
        threading.Thread(target=sample_broker, args=(start_at,), daemon=True).start()
        return start_at

    if args.processes == 1:
        config = BrokerConfig.from_url(url)

        async def ready() -> float:
            return start()

        results = [asyncio.run(run_drones(ids, config, args.rate, args.duration, ready))]
    else:
        workers = [
            subprocess.Popen(
                [
                    sys.executable,
                    __file__,
                    "--broker",
                    url,
                    "--rate",
                    str(args.rate),
                    "--duration",
                    str(args.duration),
                    "--worker-ids",
                    ",".join(map(str, group)),
                ],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
            )
            for group in groups
        ]
        for worker in workers:
            assert worker.stdout is not None
            if worker.stdout.readline().strip() != "ready":
                raise SystemExit("a worker did not connect to the broker")
        start_at = start()
        for worker in workers:
            assert worker.stdin is not None
            worker.stdin.write(f"{start_at!r}\n")
            worker.stdin.flush()
        results = []
        for worker in workers:
            out, _ = worker.communicate()
            if worker.returncode != 0:
                raise SystemExit(f"a worker failed with exit code {worker.returncode}")
            results.append(json.loads(out))
    deadline = time.monotonic() + 5.0
    while len(broker_samples) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    broker_cpu = broker_samples[1] - broker_samples[0] if len(broker_samples) == 2 else math.nan

    latencies = sorted(x for r in results for x in r["latencies_s"])
    lateness = sorted(x for r in results for x in r["tick_lateness_s"])
    published = sum(sum(r["published"].values()) for r in results)
    expected = published * (args.drones - 1)
    wall = args.duration
    ms = 1000.0
    return {
        "drones": args.drones,
        "processes": args.processes,
        "rate_hz": args.rate,
        "duration_s": args.duration,
        "states_published": published,
        "states_expected": expected,
        "states_received": len(latencies),
        "delivery_ratio": len(latencies) / expected if expected else math.nan,
        "latency_p50_ms": percentile(latencies, 50) * ms,
        "latency_p90_ms": percentile(latencies, 90) * ms,
        "latency_p99_ms": percentile(latencies, 99) * ms,
        "latency_max_ms": (latencies[-1] if latencies else math.nan) * ms,
        "publish_call_max_ms": max(r["publish_call_max_s"] for r in results) * ms,
        "tick_lateness_p99_ms": percentile(lateness, 99) * ms,
        "publish_replaced": sum(r["replaced"] for r in results),
        "publish_expired": sum(r["expired"] for r in results),
        "dropped": sum(r["dropped"] for r in results),
        "disconnects": sum(r["disconnects"] for r in results),
        "bus_cpu_percent_of_a_core": 100.0 * sum(r["cpu_s"] for r in results) / wall,
        "bus_cpu_percent_per_drone": 100.0 * sum(r["cpu_s"] for r in results) / wall / args.drones,
        "broker_cpu_percent_of_a_core": 100.0 * broker_cpu / wall,
        "machine_cores": os.cpu_count(),
    }


def print_figures(f: dict[str, Any]) -> None:
    print(
        f"{f['drones']} drones at {f['rate_hz']:g} Hz for {f['duration_s']:g} s "
        f"in {f['processes']} process(es), {f['machine_cores']} cores"
    )
    print(
        f"  delivered {f['states_received']}/{f['states_expected']} states "
        f"({100 * f['delivery_ratio']:.2f} %), dropped {f['dropped']}, "
        f"replaced {f['publish_replaced']}, expired {f['publish_expired']}, "
        f"disconnects {f['disconnects']}"
    )
    print(
        f"  latency p50 {f['latency_p50_ms']:.2f} ms  p90 {f['latency_p90_ms']:.2f} ms  "
        f"p99 {f['latency_p99_ms']:.2f} ms  max {f['latency_max_ms']:.2f} ms"
    )
    print(
        f"  publish() call max {f['publish_call_max_ms']:.3f} ms, "
        f"tick lateness p99 {f['tick_lateness_p99_ms']:.2f} ms"
    )
    print(
        f"  CPU: buses {f['bus_cpu_percent_of_a_core']:.1f} % of a core "
        f"({f['bus_cpu_percent_per_drone']:.2f} % per drone), "
        f"mosquitto {f['broker_cpu_percent_of_a_core']:.1f} %"
    )


if __name__ == "__main__":
    main()
