"""The runner's JSON-lines log: written by a thread in batches, and all of it at the end."""

from __future__ import annotations

import json
import time
from pathlib import Path

from flight.runner import JsonLinesLog


def lines(path: Path) -> list[dict[str, object]]:
    return [json.loads(x) for x in path.read_text().splitlines()]


def settle(path: Path, count: int) -> None:
    """Wait (briefly) for the writer thread to put ``count`` lines on disk."""
    deadline = time.monotonic() + 2.0
    while len(path.read_text().splitlines()) < count and time.monotonic() < deadline:
        time.sleep(0.01)


async def test_records_reach_the_disk_in_batches_and_all_at_close(tmp_path: Path) -> None:
    now = [100.0]
    path = tmp_path / "run.jsonl"
    log = JsonLinesLog(path, batch_s=0.25, clock=lambda: now[0])
    for k, at in enumerate((0.0, 0.05, 0.1, 0.15, 0.2)):  # younger than a batch: held
        now[0] = 100.0 + at
        log.write({"tick": k})
    time.sleep(0.05)
    assert path.read_text() == ""
    now[0] = 100.3  # the oldest held line is older than 0.25 s: the batch goes
    log.write({"tick": 5})
    settle(path, 6)
    assert [r["tick"] for r in lines(path)] == [0, 1, 2, 3, 4, 5]
    log.write({"tick": 6})
    log.flush()  # e.g. a new phase: a reader sees it at once
    settle(path, 7)
    assert lines(path)[-1] == {"tick": 6}
    log.write({"tick": 7})
    log.write({"kind": "summary"})
    await log.close()
    assert [r.get("tick", r.get("kind")) for r in lines(path)] == [*range(8), "summary"]
    assert path.read_text().endswith("}\n")
