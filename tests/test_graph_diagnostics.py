"""Graph diagnostics: the worst factors are marked only above their chi2 gate, and the graph plot
labels them in a column that cannot overlap."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from slam_movable.graph.factor_diagnostics import chi2_gate, diagnose, plot_graph


def _chain(outlier_m: float) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """Six poses along x, odometry of 1 m with 0.1 m sigmas; the last link measured ``outlier_m`` long."""
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    sig = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, 0.01), np.full(3, 0.1)])
    g.add(gtsam.PriorFactorPose3(gtsam.symbol("a", 0), gtsam.Pose3(), sig))
    for i in range(6):
        v.insert(gtsam.symbol("a", i), gtsam.Pose3(gtsam.Rot3(), np.array([float(i), 0.0, 0.0])))
    for i in range(5):
        d = outlier_m if i == 4 else 1.0 + 0.05 * (-1) ** i  # half a sigma off: inside the gate
        g.add(gtsam.BetweenFactorPose3(gtsam.symbol("a", i), gtsam.symbol("a", i + 1),
                                       gtsam.Pose3(gtsam.Rot3(), np.array([d, 0.0, 0.0])), sig))
    return g, v


def test_only_factors_above_their_gate_are_marked(tmp_path, monkeypatch):
    assert chi2_gate(6) == pytest.approx(16.81, abs=0.01) and chi2_gate(0) == float("inf")
    g, v = _chain(outlier_m=3.0)  # 2 m off at 0.1 m: chi2 400
    d = diagnose(g, v, {"a": "day 1"}, k=4, marginals=False)
    flags = [(w["keys"], w["above_gate"]) for w in d["worst"]]
    assert flags[0] == (["a4", "a5"], True) and not any(f for _, f in flags[1:])
    labels: list[str] = []
    import matplotlib.axes

    real = matplotlib.axes.Axes.annotate
    monkeypatch.setattr(matplotlib.axes.Axes, "annotate",
                        lambda self, text, *a, **k: labels.append(text) or real(self, text, *a, **k))
    plot_graph(tmp_path / "g.png", g, v, d)
    assert (tmp_path / "g.png").stat().st_size > 0
    assert labels == ["odometry chi2 400 (gate 16.8)"]
    g, v = _chain(outlier_m=1.05)
    labels.clear()
    plot_graph(tmp_path / "h.png", g, v, diagnose(g, v, {}, k=4, marginals=False))
    assert labels == []  # nothing beyond its gate: nothing marked "worst"
