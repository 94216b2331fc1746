"""Integrity monitoring while localized (``configs/localization.yaml: integrity``, docs/backend.md).

Continuous re-localization confirms whatever pose it starts from: a pose in the neighbouring aisle is
matched again at every frame, and the GPS factors, down-weighted by the robust kernel as outliers,
never pull it back. The monitor compares every GPS fix with the online estimate; when the mean
residual of the last ``gps_window`` fixes is beyond ``gps_gate`` (chi2, 2 dof, under the fixes'
covariance) the localization has lost its integrity: the caller drops the localized state and
re-initialises through the ambiguity check. Map-match residuals (the correction a match applies to the
prediction) are tracked beside it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass

import numpy as np

from slam_movable.localization.config import IntegrityParams
from slam_movable.localization.hypotheses import mahalanobis2


@dataclass
class IntegrityEvent:
    """``kind``: ``integrity_lost`` (GPS disagrees: localized state dropped), ``reinitialised`` (a pose
    accepted again by the ambiguity check), ``ambiguous`` (an initial pose / re-initialisation refused:
    a distinct rival fits about as well)."""

    kind: str
    stamp: float
    frame: int = -1
    chi2: float = float("nan")
    residual_m: float = float("nan")
    detail: str = ""

    def to_dict(self) -> dict:
        d = asdict(self)
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in d.items()}


class IntegrityMonitor:
    """GPS residuals vs the estimate (a window of the last fixes) and map-match residuals."""

    def __init__(self, p: IntegrityParams):
        self.p = p
        self.window: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=max(p.gps_window, 1))
        self.gps_chi2: list[float] = []  # per fix: chi2 of the window's mean residual (once it is full)
        self.gps_residual_m: list[float] = []  # per fix: |fix - estimate| (x/y, m)
        self.match_residual_m: list[float] = []  # per accepted match: correction of the prediction (m)

    def reset(self) -> None:
        """Forget the window (after a (re-)initialisation: residuals before it measured another pose)."""
        self.window.clear()

    def gps(self, fix_enu: np.ndarray, fix_cov: np.ndarray, estimate: np.ndarray) -> float:
        """Add a fix (ENU m, 3x3 m^2) against the estimate (T_world_sensor); returns the window's chi2
        (NaN until the window is full)."""
        r = np.asarray(fix_enu, float)[:2] - np.asarray(estimate, float)[:2, 3]
        C = np.asarray(fix_cov, float)[:2, :2]
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(C))):
            return float("nan")
        self.window.append((r, C))
        self.gps_residual_m.append(float(np.hypot(*r)))
        if len(self.window) < (self.window.maxlen or 0):
            return float("nan")
        chi2 = mahalanobis2(np.mean([w[0] for w in self.window], axis=0),
                            np.mean([w[1] for w in self.window], axis=0))
        self.gps_chi2.append(chi2)
        return chi2

    def lost(self, chi2: float) -> bool:
        """True when ``chi2`` (from :meth:`gps`) says the GPS consistently disagrees."""
        return bool(np.isfinite(chi2) and chi2 > self.p.gps_gate) or chi2 == float("inf")

    def match(self, T_pred: np.ndarray, T_match: np.ndarray) -> None:
        self.match_residual_m.append(float(np.linalg.norm((np.linalg.inv(T_pred) @ T_match)[:3, 3])))

    def summary(self) -> dict:
        def stats(v: list[float]) -> dict:
            a = np.asarray(v, float)
            a = a[np.isfinite(a)]
            return {"n": len(a), "mean": float(a.mean()) if len(a) else None,
                    "max": float(a.max()) if len(a) else None}

        mr = np.asarray(self.match_residual_m, float)
        return {"gps_window_chi2": stats(self.gps_chi2), "gps_residual_m": stats(self.gps_residual_m),
                "match_residual_m": stats(self.match_residual_m),
                "match_residual_large": int((mr > self.p.match_residual_m).sum()),
                "gps_gate": self.p.gps_gate, "gps_window": self.p.gps_window}
