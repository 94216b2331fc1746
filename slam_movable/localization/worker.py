"""The map registrations of the localization loop in a process of their own.

small_gicp holds Python's GIL while it registers, so a thread cannot overlap the continuous
re-localization's ICP (about a third of the loop's main-thread time) with the next frame's features and
odometry. :class:`MatchWorker` runs a copy of the :class:`~slam_movable.localization.relocalize.Relocalizer`
(its prior map and its submap cache) in a child interpreter; the loop hands it frame k's registration,
extracts frame k+1's features and odometry meanwhile, and only then takes the match (see
``pipeline.localization_steps``). Every registration of a run goes to the worker, in the loop's order,
so its submap cache evolves as in-process and the results are the same, bit for bit
(``tests/test_localization_worker.py``). The GPS consistency and ambiguity checks stay in the loop's
process.

The child is a fresh ``python -m slam_movable.localization.worker`` (not ``multiprocessing``'s spawn,
which re-imports the caller's ``__main__`` and so breaks a user's script without a main guard); requests
and replies are pickled over two pipes.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import traceback
from multiprocessing.connection import Connection
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from slam_movable.errors import SlamMovableError

if TYPE_CHECKING:
    from slam_movable.config import Config
    from slam_movable.localization.hypotheses import Hypothesis
    from slam_movable.localization.relocalize import Match
    from slam_movable.mapping.prior_map import PriorMap

log = logging.getLogger("slam_movable.localization")


class WorkerError(SlamMovableError):
    """The map-matching worker process failed or exited."""


class Pending:
    """A request handed to the worker; :meth:`result` waits for its reply."""

    def __init__(self, worker: MatchWorker):
        self._worker = worker
        self._done = False
        self._value: Any = None

    def result(self) -> Any:
        if not self._done:
            self._value = self._worker._reply(self)
            self._done = True
        return self._value


class PendingMatch(Pending):
    """A continuous re-localization handed to the worker; :meth:`result` waits for its Match."""

    def result(self) -> Match:
        return super().result()


class MatchWorker:
    """A child process holding a Relocalizer of ``prior_map``: the registration half of
    :class:`~slam_movable.localization.relocalize.Relocalizer`'s interface (``match``,
    ``initial_hypotheses``, ``recover_hypotheses``), plus :meth:`submit_match`, which returns at once.
    One request is in flight at a time; a new one first collects the last. :meth:`close` (or the
    context manager) stops the child."""

    def __init__(self, cfg: Config, prior_map: PriorMap):
        to_child_r, to_child_w = os.pipe()
        from_child_r, from_child_w = os.pipe()
        root = str(Path(__file__).resolve().parents[2])  # the checkout this package is imported from
        env = dict(os.environ)
        paths = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
        env["PYTHONPATH"] = os.pathsep.join([root, *paths])
        env.setdefault("OMP_NUM_THREADS", "1")
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "slam_movable.localization.worker", str(to_child_r), str(from_child_w)],
            pass_fds=(to_child_r, from_child_w), env=env, close_fds=True)
        os.close(to_child_r)
        os.close(from_child_w)
        self._send = Connection(to_child_w, readable=False)
        self._recv = Connection(from_child_r, writable=False)
        self._pending: Pending | None = None
        self._closed = False
        self._call("init", cfg, prior_map)  # sent now; the child loads while the loop starts

    # ------------------------------------------------------------------ the Relocalizer's registrations
    def submit_match(self, source: np.ndarray, T_pred: np.ndarray) -> PendingMatch:
        """Start :meth:`Relocalizer.match` of ``source`` at ``T_pred`` in the worker; returns at once."""
        pending = PendingMatch(self)
        self._call("match", np.asarray(source), np.asarray(T_pred), pending=pending)  # dtypes as they are
        return pending

    def match(self, source: np.ndarray, T_pred: np.ndarray) -> Match:
        return self.submit_match(source, T_pred).result()

    def initial_hypotheses(self, source: np.ndarray, gps_xyz: np.ndarray | None,
                           seeds: list[tuple[np.ndarray, str]] | None = None
                           ) -> tuple[list[Hypothesis], float, np.ndarray] | None:
        return self._call("initial_hypotheses", np.asarray(source), gps_xyz, seeds).result()

    def recover_hypotheses(self, source: np.ndarray, T_pred: np.ndarray
                           ) -> tuple[list[Hypothesis], float, int]:
        return self._call("recover_hypotheses", np.asarray(source), T_pred).result()

    # ------------------------------------------------------------------ plumbing
    def _call(self, name: str, *args: Any, pending: Pending | None = None) -> Pending:
        if self._closed:
            raise WorkerError("the map-matching worker is closed")
        if self._pending is not None:
            self._pending.result()
        pending = pending or Pending(self)
        try:
            self._send.send((name, args))
        except (BrokenPipeError, OSError) as exc:
            raise self._died(f"sending '{name}'") from exc
        self._pending = pending
        return pending

    def _reply(self, pending: Pending) -> Any:
        if pending is not self._pending:
            raise WorkerError("the map-matching worker's replies were taken out of order")
        self._pending = None
        try:
            ok, value = self._recv.recv()
        except (EOFError, OSError) as exc:
            raise self._died("waiting for a reply") from exc
        if not ok:
            raise WorkerError(f"the map-matching worker failed: {value}")
        return value

    def _died(self, doing: str) -> WorkerError:
        code = self._proc.poll()
        state = "still running" if code is None else f"exit code {code}"
        return WorkerError(f"the map-matching worker process failed ({state}) while {doing}: killed, out "
                           "of memory, or see its error above")

    def close(self) -> None:
        """Stop the child (waits for it; kills it after 10 s)."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._pending is not None:
                self._pending.result()
            self._send.send(("stop", ()))
        except (SlamMovableError, OSError):
            pass
        for c in (self._send, self._recv):
            c.close()
        try:
            self._proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()

    def __enter__(self) -> MatchWorker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if not getattr(self, "_closed", True):
            self.close()


def serve(inbox: Connection, outbox: Connection) -> None:
    """The child's loop: ``init`` builds the Relocalizer, then each request is one of its methods."""
    from slam_movable.localization.relocalize import Relocalizer

    reloc: Relocalizer | None = None
    while True:
        try:
            name, args = inbox.recv()
        except EOFError:  # the parent is gone
            return
        if name == "stop":
            return
        try:
            if name == "init":
                reloc = Relocalizer(*args)
                value: Any = None
            elif reloc is None:
                raise RuntimeError(f"'{name}' before 'init'")
            else:
                value = getattr(reloc, name)(*args)
            outbox.send((True, value))
        except Exception as exc:  # handed to the parent, raised there
            outbox.send((False, f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))


if __name__ == "__main__":
    serve(Connection(int(sys.argv[1]), writable=False), Connection(int(sys.argv[2]), readable=False))
