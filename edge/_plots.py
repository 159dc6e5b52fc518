"""Figures of ``edge simulate`` (matplotlib, written to files; no display needed)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def write_plots(runs: Sequence[dict[str, Any]], folder: Path) -> list[Path]:
    """Goodput per drone against the number of drones per policy, and per drone against the
    share of its frames it overlapped another drone (where overlap costs data)."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    fig, ax = plt.subplots(figsize=(6, 4))
    for policy in sorted({str(r["policy"]) for r in runs}):
        rs = sorted((r for r in runs if r["policy"] == policy), key=lambda r: int(r["drones"]))
        ax.plot(
            [r["drones"] for r in rs],
            [r["goodput_bps_per_drone"] for r in rs],
            marker="o",
            label=policy,
        )
    ax.set_xlabel("drones")
    ax.set_ylabel("goodput per drone (bit/s, good CRC)")
    ax.set_title("Data delivered: positioning policy vs straight baseline")
    ax.grid(True, alpha=0.3)
    ax.legend()
    path = folder / "goodput_vs_drones.png"
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    paths.append(path)
    fig, ax = plt.subplots(figsize=(6, 4))
    for policy in sorted({str(r["policy"]) for r in runs}):
        xs, ys = [], []
        for r in runs:
            if r["policy"] != policy:
                continue
            for d in r["per_drone"]:
                xs.append(d["overlap_fraction"])
                ys.append(d["goodput_bps"])
        ax.scatter(xs, ys, label=policy, alpha=0.7)
    ax.set_xlabel("share of the drone's frames overlapping another drone in the image")
    ax.set_ylabel("goodput (bit/s)")
    ax.set_title("Overlap costs data")
    ax.grid(True, alpha=0.3)
    ax.legend()
    path = folder / "overlap_cost.png"
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    paths.append(path)
    return paths
