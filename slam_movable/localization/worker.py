"""The map registrations of the localization loop in a process of their own.

small_gicp holds Python's GIL while it registers, so a thread cannot overlap the continuous
re-localization's ICP (about a third of the loop's main-thread time) with the next frame's features and
odometry. :class:`MatchWorker` runs a copy of the :class:`~slam_movable.localization.relocalize.Relocalizer`
(its prior map and its submap cache) in a child interpreter (:mod:`slam_movable.child`); the loop hands
it frame k's registration, extracts frame k+1's features and odometry meanwhile, and only then takes
the match (``loops.localization.LocalizationRun``). Every registration of a run goes to the worker, in the
loop's order, so its submap cache evolves as in-process and the results are the same, bit for bit
(``tests/test_loop_processes.py``). The GPS consistency and ambiguity checks stay in the loop's
process.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from slam_movable.child import Child, ChildError, Pending, serve

if TYPE_CHECKING:
    from slam_movable.config import Config
    from slam_movable.localization.hypotheses import Hypothesis
    from slam_movable.localization.relocalize import Match, Relocalizer
    from slam_movable.mapping.prior_map import PriorMap

WorkerError = ChildError  # what a failing worker raises


class PendingMatch(Pending):
    """A continuous re-localization handed to the worker; :meth:`result` waits for its Match."""

    def result(self) -> Match:
        return super().result()


class MatchWorker(Child):
    """A child process holding a Relocalizer of ``prior_map``: the registration half of
    :class:`~slam_movable.localization.relocalize.Relocalizer`'s interface (``match``,
    ``initial_hypotheses``, ``recover_hypotheses``), plus :meth:`submit_match`, which returns at once.
    Source clouds are sent as they are (their dtype decides the range crop)."""

    def __init__(self, cfg: Config, prior_map: PriorMap):
        super().__init__("slam_movable.localization.worker", "map-matching worker", cfg, prior_map)

    def submit_match(self, source: np.ndarray, T_pred: np.ndarray) -> PendingMatch:
        """Start :meth:`Relocalizer.match` of ``source`` at ``T_pred`` in the worker; returns at once."""
        pending = PendingMatch(self)
        self.call("match", np.asarray(source), np.asarray(T_pred), pending=pending)
        return pending

    def match(self, source: np.ndarray, T_pred: np.ndarray) -> Match:
        return self.submit_match(source, T_pred).result()

    def initial_hypotheses(self, source: np.ndarray, gps_xyz: np.ndarray | None,
                           seeds: list[tuple[np.ndarray, str]] | None = None
                           ) -> tuple[list[Hypothesis], float, np.ndarray] | None:
        return self.call("initial_hypotheses", np.asarray(source), gps_xyz, seeds).result()

    def recover_hypotheses(self, source: np.ndarray, T_pred: np.ndarray
                           ) -> tuple[list[Hypothesis], float, int]:
        return self.call("recover_hypotheses", np.asarray(source), T_pred).result()


def _relocalizer(cfg: Config, prior_map: PriorMap) -> Relocalizer:  # the child's object
    from slam_movable.localization.relocalize import Relocalizer

    return Relocalizer(cfg, prior_map)


if __name__ == "__main__":
    serve(_relocalizer)
