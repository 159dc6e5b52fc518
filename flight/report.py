"""Figures and tables of an evaluation (matplotlib, headless).

The two figures of the paper (distribution of the added moving distance of the drones that
detoured, distribution of the wait time of the drones that waited), with the paper's reported
levels marked; the trajectories from above and as the camera sees them; and the camera's image
over time (drone disks, overlaps in red).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from flight.camera import Camera

if TYPE_CHECKING:
    from flight.sim import Evaluation, RunResult

PAPER_ADDED_UNDER_1M = 0.5  # "under one meter in about 50 % of cases"
PAPER_WAIT_WITHIN_1S = "most cases"


def comparison_table(paper: dict[str, object], straight: dict[str, object] | None) -> str:
    """The side-by-side table ``flight simulate`` prints."""

    def pct(v: object) -> str:
        return "n/a" if v is None else f"{100 * float(v):.1f} %"  # type: ignore[arg-type]

    rows = [
        ("metric", "this run", "paper (Figs. 6-7)", "straight baseline"),
        (
            "overlap frames",
            str(paper["overlap_frames"]),
            "not reported",
            str(straight["overlap_frames"]) if straight else "-",
        ),
        (
            "drones arrived",
            pct(paper["arrived_fraction"]),
            "all (implied)",
            pct(straight["arrived_fraction"]) if straight else "-",
        ),
        (
            "deadlocks (runs at time limit)",
            str(paper["deadlocks"]),
            "not reported",
            str(straight["deadlocks"]) if straight else "-",
        ),
        (
            "detouring drones, added < 1 m",
            pct(paper["added_distance_under_1m_fraction"]),
            "about 50 %",
            "-",
        ),
        ("waiting drones, wait <= 1 s", pct(paper["wait_within_1s_fraction"]), "most cases", "-"),
        ("drones that detoured", pct(paper["detoured_fraction"]), "not reported", "-"),
        ("drones that waited", str(len(paper["wait_time_s"])), "not reported", "-"),  # type: ignore[arg-type]
    ]
    widths = [max(len(r[c]) for r in rows) for c in range(4)]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def write_plots(
    evaluation: Evaluation,
    out_dir: str | Path,
    camera: Camera,
    baseline: Evaluation | None = None,
    example: RunResult | None = None,
) -> list[Path]:
    """Write the PNG figures into ``out_dir``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = evaluation.summary()
    written: list[Path] = []

    added = np.asarray(summary["added_distance_m"], dtype=float)
    share = float(np.mean(added < 1.0)) if added.size else 0.0
    written.append(
        _paper_histogram(
            added, out / "added_distance.png", "tab:blue",
            f"1 m: {100 * share:.0f} % below (paper: about 50 %)",
            "increase in moving distance [m] (drones that detoured)",
            "Increase in moving distance (paper Fig. 6)",
        )
    )  # fmt: skip
    waits = np.asarray(summary["wait_time_s"], dtype=float)
    share = float(np.mean(waits <= 1.0 + 1e-9)) if waits.size else 0.0
    written.append(
        _paper_histogram(
            waits, out / "wait_time.png", "tab:green",
            f"1 s: {100 * share:.0f} % within (paper: most cases)",
            "wait time [s] (drones that waited)", "Wait time (paper Fig. 7)",
        )
    )  # fmt: skip

    run = example or (evaluation.runs[0] if evaluation.runs else None)
    if run is not None and run.positions.shape[0] > 1:
        fig, (top, cam) = plt.subplots(1, 2, figsize=(12, 5))
        for k, d in enumerate(run.drones):
            path = run.positions[:, k, :]
            (line,) = top.plot(path[:, 0], path[:, 1], lw=1.2, label=f"drone {d.drone_id}")
            top.plot(*d.start[:2], "o", color=line.get_color())
            top.plot(*d.destination[:2], "*", color=line.get_color(), ms=10)
            uv = path[:, [0, 2]] / path[:, 1:2]
            px = camera.to_pixels(uv)
            cam.plot(px[:, 0], px[:, 1], lw=1.2, color=line.get_color())
        top.plot(0, 0, "k^", ms=10, label="camera")
        top.set_xlabel("x [m]")
        top.set_ylabel("y (optical axis) [m]")
        top.set_title(f"Trajectories from above (run seed {run.seed}, {run.policy})")
        top.set_aspect("equal")
        top.legend(fontsize=7, loc="upper left")
        cam.set_xlim(0, camera.intrinsics.width_px)
        cam.set_ylim(camera.intrinsics.height_px, 0)
        cam.set_aspect("equal")
        cam.set_title("Trajectories in the camera image [px]")
        fig.tight_layout()
        written.append(_save(fig, out / "trajectories.png"))

        frames = np.linspace(0, run.positions.shape[0] - 1, 6).astype(int)
        fig, axes = plt.subplots(2, 3, figsize=(13, 5.5))
        d_r = 0.12
        for ax, f in zip(axes.ravel(), frames, strict=True):
            centres, radii = camera.project(run.positions[f], d_r)
            over = (
                run.overlap_pairs[f].any(axis=1)
                if run.overlap_pairs.size
                else np.zeros(len(radii), bool)
            )
            for c, r, o in zip(centres, radii, over, strict=True):
                ax.add_patch(
                    Circle((c[0], c[1]), r, color="tab:red" if o else "tab:blue", alpha=0.8)
                )
            ax.set_xlim(0, camera.intrinsics.width_px)
            ax.set_ylim(camera.intrinsics.height_px, 0)
            ax.set_aspect("equal")
            ax.set_title(f"t = {run.times[f]:.1f} s", fontsize=9)
            ax.tick_params(labelsize=6)
        fig.suptitle("The camera's image over time (overlapping drones in red)")
        fig.tight_layout()
        written.append(_save(fig, out / "camera_image.png"))

    if baseline is not None:
        fig, ax = plt.subplots(figsize=(5, 4))
        names = ["paper policy", "straight baseline"]
        vals = [int(summary["overlap_frames"]), int(baseline.summary()["overlap_frames"])]  # type: ignore[call-overload]
        ax.bar(names, vals, color=["tab:blue", "tab:red"])
        ax.set_ylabel("overlap frames (summed over runs)")
        ax.set_title("Overlap in the image")
        fig.tight_layout()
        written.append(_save(fig, out / "overlap_frames.png"))
    return written


def _paper_histogram(
    values: np.ndarray, path: Path, colour: str, level: str, xlabel: str, title: str
) -> Path:
    """One of the paper's two distributions, with its reported level (at 1) marked."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    if values.size:
        bins = np.linspace(0, max(3.0, float(values.max())), 31).tolist()
        ax.hist(values, bins=bins, color=colour, edgecolor="white",
                label=f"this run (n = {values.size})")  # fmt: skip
        ax.axvline(1.0, color="tab:red", ls="--", label=level)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("drones")
    ax.set_title(title)
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    fig.tight_layout()
    return _save(fig, path)


def _save(fig: object, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110)  # type: ignore[attr-defined]
    plt.close(fig)  # type: ignore[arg-type]
    return path
