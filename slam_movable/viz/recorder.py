"""The recorder hook of the loops: :class:`Recorder` does nothing (the default, free: no import, one
method call per frame); :class:`slam_movable.viz.rerun_recorder.RerunRecorder` writes a Rerun recording.

The loops call, in this order::

    rec.attach(front_end, prior_map, dataset)   # before the loop: the map, the filter's removed points
    rec.localized(step, record, localizer, clock)   # every localized frame (loops.localization)
    rec.pose(index, stamp, T_world_sensor, ...)     # or, for a loop without a map (odometry), per frame
    rec.finished(result)                            # after it: the final trajectory

``rec.scope(name)`` puts what follows under its own entity path (``world/<name>/...``): the demo's two
runs, the days of a map extension. :func:`recording` opens the recorder that ``--rerun FILE.rrd`` /
``--rerun-spawn`` ask for, and closes it (the file appears complete under its name, or not at all).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from slam_movable.errors import ConfigError

RERUN_HINT = "pip install 'slam-movable[viz]' (or pip install rerun-sdk)"


class Recorder:
    """No-op recorder: every hook returns at once."""

    enabled = False

    def scope(self, name: str) -> None:
        """Record what follows under ``world/<name>`` (a second run of the same command)."""

    def attach(self, front_end: Any, prior_map: Any = None, dataset: Any = None) -> None:
        """Before the loop: the map cloud, and a hook on the front end's movable filter."""

    def localized(self, step: Any, record: Any, localizer: Any, clock: Any) -> None:
        """One frame of the localization loop (a ``loops.localization.LocalizedFrame``, its
        ``FrameRecord``)."""

    def pose(self, index: int, stamp: float, T_world_sensor: Any, *, frame: Any = None, static: Any = None,
             gt: Any = None, gps: Any = None, clock: Any = None) -> None:
        """One frame of any loop: the scan (``frame`` all points, ``static`` kept), the pose, the
        ground truth, the GPS fix (ENU position, covariance) and the stage clock."""

    def finished(self, result: Any) -> None:
        """After the loop: a ``LocalizationResult`` (its final trajectory)."""

    def close(self, ok: bool = True) -> None:
        """Finish the recording (``ok`` False: the run failed)."""


NO_RECORDER = Recorder()

#: help texts of the ``--rerun`` / ``--rerun-spawn`` options, shared by every command that records
RERUN_HELP = "Write a Rerun recording of the run (scans, map, matches, trajectories, GPS, timings)."
SPAWN_HELP = "Open the Rerun viewer and stream the run to it live (needs a display)."


def display_available() -> bool:
    """Whether a viewer window can open here (Linux/BSD: an X11 or Wayland display)."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def check_rerun_options(path: Path | None, spawn: bool) -> None:
    """User errors of ``--rerun`` / ``--rerun-spawn``, raised before any work is done."""
    if spawn and not display_available():
        raise ConfigError("--rerun-spawn: no display here (DISPLAY and WAYLAND_DISPLAY are unset), so no "
                          "viewer can open; write a recording with --rerun FILE.rrd and open it with "
                          "`rerun FILE.rrd` on a machine with a display")
    if path is not None:
        path = Path(path)
        if path.is_dir():
            raise ConfigError(f"--rerun {path}: is a folder; give a file name such as run.rrd")
        if path.suffix != ".rrd":
            raise ConfigError(f"--rerun {path}: a Rerun recording is a .rrd file (e.g. {path.stem}.rrd)")
    if path is not None or spawn:
        try:
            import rerun  # noqa: F401
        except ImportError as exc:
            raise ConfigError(f"--rerun / --rerun-spawn need the Rerun SDK: {RERUN_HINT}") from exc


@contextmanager
def recording(path: Path | None, spawn: bool, cfg: Any, name: str) -> Iterator[Recorder]:
    """The recorder for ``--rerun PATH`` / ``--rerun-spawn`` (:data:`NO_RECORDER` without either). The
    file is written as ``PATH.part`` and renamed when the command succeeds; when it fails, the part
    file is kept for a look at what happened, and named in the log."""
    if path is None and not spawn:
        yield NO_RECORDER
        return
    check_rerun_options(path, spawn)
    from slam_movable.viz.rerun_recorder import RerunRecorder

    rec = RerunRecorder(cfg, path, spawn=spawn, name=name)
    try:
        yield rec
    except BaseException:
        rec.close(ok=False)
        raise
    rec.close(ok=True)
