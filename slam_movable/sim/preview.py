"""Preview PNGs (matplotlib, Agg): a top view of each day's world with the parked vehicles and the
routes of that day's sequences, and one scan per sequence coloured by label (top view and range
image)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slam_movable import labels as sk

_CLASS_COLOURS = {
    sk.ROAD: "#5a5a5a",
    sk.PARKING: "#8a6fa8",
    sk.SIDEWALK: "#c08fc0",
    sk.LANE_MARKING: "#ffffff",
    sk.TERRAIN: "#9bbf5a",
    sk.BUILDING: "#e6a020",
    sk.FENCE: "#b4783c",
    sk.OTHER_STRUCTURE: "#dd7744",
    sk.VEGETATION: "#2e8b2e",
    sk.TRUNK: "#7a4a1a",
    sk.POLE: "#f0f060",
    sk.TRAFFIC_SIGN: "#ff3030",
    sk.OTHER_OBJECT: "#40e0d0",
    sk.CAR: "#1f5fff",
    sk.TRUCK: "#1030a0",
    sk.OTHER_VEHICLE: "#6060ff",
    sk.PERSON: "#ff40ff",
    sk.BICYCLIST: "#ff9090",
    sk.BICYCLE: "#ff9090",
    sk.MOVING_CAR: "#00e5ff",
    sk.MOVING_TRUCK: "#00e5ff",
    sk.MOVING_OTHER_VEHICLE: "#00e5ff",
    sk.MOVING_PERSON: "#ff0080",
    sk.MOVING_BICYCLIST: "#ff6000",
}
_FOOT = {
    "building": "#e6a020",
    "sidewalk": "#d8c0d8",
    "island": "#b8d890",
    "pole": "#b0b020",
    "tree": "#2e8b2e",
    "fence": "#b4783c",
    "shelter": "#dd7744",
    "bollard": "#888800",
    "sign": "#ff3030",
    "entrance": "#80c0ff",
}


def label_colours(labels: np.ndarray) -> np.ndarray:
    """(N, 3) RGB in [0, 1] for SemanticKITTI labels."""
    from matplotlib.colors import to_rgb

    lut = np.full((1 << 16, 3), 0.5)
    for c, hexcol in _CLASS_COLOURS.items():
        lut[c] = to_rgb(hexcol)
    return lut[sk.semantic(labels)]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_day(world, plans: list, day: int, path: Path) -> None:
    """Top view of ``day``: static footprints, the first sequence's parked vehicles, all routes."""
    from matplotlib.patches import Polygon, Rectangle

    plt = _plt()
    fig, ax = plt.subplots(figsize=(13, 11), dpi=110)
    ax.set_facecolor("#dfe8d0")
    x0, x1, y0, y1 = world.bounds
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="#b9b9b9", zorder=0))
    for sl in world.slots:
        ax.add_patch(Rectangle((sl.x - 1.25, sl.y - 2.5), 2.5, 5.0, fill=False, lw=0.3, ec="white", zorder=1))
    for kind, poly in world.footprints:
        col = _FOOT.get(kind, "#999999")
        if len(poly) == 2:
            ax.plot(poly[:, 0], poly[:, 1], color=col, lw=1.5, zorder=2)
        else:
            ax.add_patch(Polygon(poly, closed=True, color=col, zorder=2 if kind != "sidewalk" else 1))
    day_plans = [p for p in plans if p.day.day == day]
    if day_plans:
        for o in day_plans[0].parked:
            b = o.box(0.0)
            c, s = np.cos(b.yaw), np.sin(b.yaw)
            hx, hy = b.size[0] / 2, b.size[1] / 2
            corners = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]]) @ np.array([[c, s], [-s, c]])
            col = _CLASS_COLOURS.get(o.model.label, "#1f5fff")
            ax.add_patch(Polygon(corners + b.center[:2], closed=True, color=col, zorder=3))
    colours = ["#d62728", "#ff7f0e", "#9467bd", "#17becf", "#e377c2", "#8c564b", "#2ca02c"]
    for k, p in enumerate(day_plans):
        ts = np.arange(0, p.frames / 10.0, 0.1)
        xy, _ = p.route.at(ts)
        col = colours[p.index % len(colours)]
        ax.plot(xy[:, 0], xy[:, 1], color=col, lw=2.0, zorder=5, label=f"seq {p.name} ({p.frames} frames)")
        ax.plot(*xy[0], "o", color=col, ms=9, zorder=6)
        ax.plot(*xy[-1], "s", color=col, ms=7, zorder=6)
        for m in p.movers[:40]:
            mxy, _ = m.path.at(ts[::10] + m.t0)
            ax.plot(mxy[:, 0], mxy[:, 1], ":", color="#404040", lw=0.7, zorder=4)
        _ = k
    occupied = sum(1 for o in day_plans[0].parked if o.slot >= 0) if day_plans else 0
    ax.set_title(
        f"day {day}: {occupied}/{len(world.slots)} slots taken "
        f"({100.0 * occupied / max(1, len(world.slots)):.0f} %), seed {world.seed}; o start, s end"
    )
    ax.set_aspect("equal")
    ax.set_xlim(x0 - 30, x1 + 30)
    ax.set_ylim(world.street_y - 20, y1 + 15)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.legend(loc="lower left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_scan(
    points: np.ndarray, labels: np.ndarray, rings: np.ndarray | None, title: str, path: Path
) -> None:
    """One scan coloured by label: top view (60 m around the sensor) and the range image."""
    plt = _plt()
    col = label_colours(labels)
    fig = plt.figure(figsize=(14, 11), dpi=110)
    ax = fig.add_axes((0.05, 0.3, 0.9, 0.66))
    ax.set_facecolor("black")
    order = np.argsort(points[:, 2])
    ax.scatter(points[order, 0], points[order, 1], c=col[order], s=1.2, marker=".", linewidths=0)
    ax.set_xlim(-60, 60)
    ax.set_ylim(-45, 45)
    ax.set_aspect("equal")
    ax.set_title(title)
    present = sorted(set(sk.semantic(labels).tolist()))
    from matplotlib.patches import Patch

    ax.legend(
        handles=[
            Patch(color=_CLASS_COLOURS.get(c, "#808080"), label=sk.NAMES.get(c, str(c))) for c in present
        ],
        loc="upper left",
        fontsize=7,
        ncol=2,
        framealpha=0.6,
    )
    if rings is not None:
        ax2 = fig.add_axes((0.05, 0.04, 0.9, 0.22))
        az = np.degrees(np.arctan2(points[:, 1], points[:, 0]))
        ax2.set_facecolor("black")
        ax2.scatter(-az, -rings.astype(float), c=col, s=1.5, marker="s", linewidths=0)
        ax2.set_xlim(-180, 180)
        ax2.set_xlabel("azimuth (deg, clockwise)")
        ax2.set_ylabel("-ring")
    fig.savefig(path)
    plt.close(fig)


def write_previews(out: Path, world, plans: list, cfg, seed: int) -> list[Path]:
    """Day top views and one labelled scan per simulated sequence under ``out/preview``."""
    from slam_movable.io.semantickitti import read_label

    pdir = Path(out) / "preview"
    pdir.mkdir(parents=True, exist_ok=True)
    written = []
    for d in sorted({p.day.day for p in plans}):
        path = pdir / f"day{d}_top.png"
        plot_day(world, plans, d, path)
        written.append(path)
    for p in plans:
        sdir = Path(out) / "sequences" / p.name
        scans = sorted((sdir / "velodyne").glob("*.bin"))
        if not scans:
            continue
        f = scans[len(scans) // 2]
        pts = np.fromfile(f, np.float32).reshape(-1, 4)
        lab = (
            read_label(sdir / "labels" / f"{f.stem}.label")
            if (sdir / "labels").exists()
            else np.zeros(len(pts))
        )
        ring_file = sdir / "rings" / f"{f.stem}.bin"
        rings = np.fromfile(ring_file, np.uint8) if ring_file.exists() else None
        path = pdir / f"scan_{p.name}_{f.stem}.png"
        plot_scan(pts, lab, rings, f"seq {p.name} frame {f.stem} (day {p.day.day}), {len(pts)} points", path)
        written.append(path)
    return written
