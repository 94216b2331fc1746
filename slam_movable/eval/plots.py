"""PNG plots (matplotlib, Agg): position error over time (the paper's Fig. 3) and trajectory over map."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from slam_movable.types import Trajectory


def plot_error(path: Path | str, stamps: np.ndarray, errors: dict[str, np.ndarray],
               accepted: np.ndarray | None = None, title: str = "") -> None:
    """Absolute position error (m) over time (s from the first frame), one line per estimate; ticks
    along the bottom mark frames with an accepted map match."""
    t = np.asarray(stamps) - (stamps[0] if len(stamps) else 0.0)
    fig, ax = plt.subplots(figsize=(9, 3.5), dpi=110)
    for name, e in errors.items():
        ax.plot(t, e, lw=1.2, label=f"{name} (MAE {np.nanmean(e):.3f} m)")
    if accepted is not None and np.any(accepted):
        ax.plot(t[np.asarray(accepted, bool)], np.zeros(int(np.sum(accepted))), "|", color="tab:green",
                ms=6, label="map match accepted")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("absolute position error [m]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title or "Position error over time")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_trajectory_map(path: Path | str, map_xyz: np.ndarray, trajectories: dict[str, Trajectory],
                        max_points: int = 200_000, title: str = "") -> None:
    """Top view (x/y, ENU m) of the map cloud with trajectories over it."""
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    pts = np.asarray(map_xyz)
    if len(pts) > max_points:
        pts = pts[np.random.default_rng(0).choice(len(pts), max_points, replace=False)]
    if len(pts):
        ax.scatter(pts[:, 0], pts[:, 1], s=0.2, c="0.6", lw=0, label="map")
    for k, (name, tr) in enumerate(trajectories.items()):
        if len(tr):  # the first (ground truth) wide and pale, so that the estimates stay visible on it
            p = tr.positions
            ax.plot(p[:, 0], p[:, 1], lw=4.0 if k == 0 else 1.2, alpha=0.45 if k == 0 else 1.0, label=name)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8, markerscale=10)
    ax.set_title(title or "Trajectory over the map")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_extension(path: Path | str, trajs: dict[str, tuple[Trajectory, Trajectory | None]],
                   maes: dict[str, float | None], filter_mode: str, fitness: float | None) -> None:
    """Top view of the composed per-day keyframe trajectories over their ground truth (the paper's
    Fig. 5); ``maes``: session -> keyframe MAE (m) for the legend."""
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    for k, (name, (est, gt)) in enumerate(trajs.items()):
        c = f"C{k % 10}"
        if gt is not None and len(gt):
            ax.plot(gt.positions[:, 0], gt.positions[:, 1], color=c, lw=5, alpha=0.25)
        if len(est):
            mae = maes.get(name)
            lab = f"{name}" + (f" (MAE {mae:.3f} m)" if mae is not None else "")
            ax.plot(est.positions[:, 0], est.positions[:, 1], color=c, lw=1.2, label=lab)
    ax.plot([], [], color="0.5", lw=5, alpha=0.25, label="ground truth (DGPS)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"Map extension, filter {filter_mode}: fitness "
                 + ("n/a" if fitness is None else f"{fitness:.4f} m^2"))
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
