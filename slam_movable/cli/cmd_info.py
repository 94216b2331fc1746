"""``slam-movable info PATH``: what a dataset holds (kind, frames, time span, points, topics, GPS)."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import typer

from slam_movable.cli.app import app
from slam_movable.config import load_config
from slam_movable.io import DatasetInfo, open_dataset
from slam_movable.io.detect import detect_kind
from slam_movable.io.kitti_odometry import kitti_sequences
from slam_movable.io.rosbag import RosbagDataset


def _when(t: float) -> str:
    if t > 1e8:  # an absolute (Unix) time
        return f"{t:.3f} ({datetime.fromtimestamp(t, tz=UTC).strftime('%Y-%m-%d %H:%M:%S')} UTC)"
    return f"{t:.3f}"


def format_info(info: DatasetInfo) -> str:
    """The text ``slam-movable info`` prints for one dataset."""
    t0, t1 = info.time_span
    rows = [
        ("path", info.path),
        ("kind", info.kind),
        ("frames", str(info.frames)),
        ("time span", f"{_when(t0)} .. {_when(t1)} s  ({t1 - t0:.3f} s)"),
        ("points", f"{info.point_range[0]} .. {info.point_range[1]} per scan"
                   + (f" ({info.counted})" if info.counted else "")),
        ("gps", "yes" if info.has_gps else "no"),
        ("ground truth", "yes" if info.has_ground_truth else "no"),
        ("labels", "yes" if info.has_labels else "no"),
    ]
    if info.sequences:
        rows.append(("sequences", ", ".join(info.sequences)))
    rows.extend(info.extra.items())
    if info.topics:
        rows.append(("topics", str(len(info.topics))))
    if info.problems:
        rows.append(("bad scans", str(len(info.problems))))
    width = max(14, max(len(key) for key, _ in rows) + 2)
    lines = [f"{key + ':':<{width}}{value}" for key, value in rows]
    if info.topics:
        width = max(len(t) for t in info.topics)
        lines.extend(f"  {topic:<{width}}  {msgtype}" for topic, msgtype in info.topics.items())
    return "\n".join(lines)


@app.command("info")
def info(
    path: Path = typer.Argument(..., help="Dataset: KITTI folder, simulated data set, .bag, ROS2 bag folder, "
                                "SqueezeSeg .npy folder, or a folder of .bin/.pcd/.ply scans."),
    sequence: str | None = typer.Option(None, "--sequence", "-s", help="KITTI sequence / drive (e.g. 01)."),
    kind: str | None = typer.Option(None, "--kind", "-k", help="Reader to use instead of guessing from PATH: "
                                    "kitti, sim, kitti-raw, kitti-tracking, kitti-object, squeezeseg, "
                                    "rosbag, folder."),
    topic: str | None = typer.Option(None, "--topic", "-t", help="PointCloud2 topic of a bag."),
    gps_topic: str | None = typer.Option(None, "--gps-topic", help="NavSatFix topic of a bag."),
    verify: int = typer.Option(0, "--verify", min=0, help="Also read N evenly spaced frames in full "
                               "(scan, times, rings, labels) and report those that fail or hold points "
                               "farther than sensor.max_point_range_m."),
    config: Path | None = typer.Option(None, "--config", "-c", help="YAML file overriding the defaults "
                                       "(the sensor section's checks: sensor.max_point_range_m, "
                                       "sensor.gps)."),
) -> None:
    """Print the kind of dataset, frame count, time span, point-count range, topics and GPS presence.
    Every scan file's size is checked, and the poses, calibration and GPS fixes as the reader opens the
    dataset; a bad scan is listed by path, a bad pose / calibration / fix named by file and line, and
    the exit status is 2."""
    sensor = load_config(config).sensor
    reader = kind or detect_kind(path)
    if reader in ("kitti", "kitti-odometry", "sim") and sequence is None and len(kitti_sequences(path)) > 1:
        blocks, problems, far = [], [], []
        for s in kitti_sequences(path):
            text, bad, beyond = _describe(open_dataset(path, kind=kind, sequence=s, sensor=sensor), verify)
            blocks.append(text)
            problems += bad
            far += beyond
        typer.echo("\n\n".join(blocks))
        _report(problems, far)
        return
    ds = open_dataset(path, kind=kind, sequence=sequence, topic=topic, gps_topic=gps_topic, sensor=sensor)
    try:
        text, problems, far = _describe(ds, verify)
    finally:
        if isinstance(ds, RosbagDataset):
            ds.close()
    typer.echo(text)
    _report(problems, far)


def _describe(ds, verify: int) -> tuple[str, list[str], list[str]]:
    """(the text of :func:`format_info`, bad scans, scans whose points beyond the configured range were
    dropped); the poses, calibration and GPS were checked when ``ds`` was opened."""
    from slam_movable.io.verify import verify_frames

    info = ds.info()
    problems = list(info.problems)
    far: list[str] = []
    if verify:
        v = verify_frames(ds, verify)
        problems += [p for p in v.problems if p not in problems]
        far = v.far
        counts = v.counts
        info.extra["verified"] = (f"{len(counts)} of {min(verify, info.frames)} frames read in full"
                                  + (f", {min(counts)} .. {max(counts)} usable points" if counts else ""))
        if far:
            info.extra["far points"] = f"in {len(far)} of the frames read (dropped)"
    return format_info(info), problems, far


def _report(problems: list[str], far: list[str] | None = None, shown: int = 20) -> None:
    """Every problem on stderr and exit status 2, or nothing when there is none. ``far``: scans that
    held points farther than ``sensor.max_point_range_m`` from the sensor (dropped when read: the data
    is suspect, not unreadable)."""
    far = far or []
    if not problems and not far:
        return
    lines = problems + far
    for p in lines[:shown]:
        typer.echo(f"error: {p}", err=True)
    if len(lines) > shown:
        typer.echo(f"error: ... and {len(lines) - shown} more", err=True)
    if problems:
        typer.echo(f"error: {len(problems)} bad scan{'s' if len(problems) > 1 else ''}; the counts above "
                   f"leave {'them' if len(problems) > 1 else 'it'} out", err=True)
    if far:
        typer.echo(f"error: {len(far)} scan{'s' if len(far) > 1 else ''} with points farther from the "
                   f"sensor than sensor.max_point_range_m (not measurements: dropped when the scan is read)",
                   err=True)
    raise typer.Exit(2)
