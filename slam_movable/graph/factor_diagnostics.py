"""Graph diagnostics: where a pose graph disagrees with itself.

For every factor the whitened residual chi2 (``|| whiten(unwhitened error) ||^2``, the robust kernel
left out, so an outlier the kernel hides still shows), per factor type the count, mean and max; the
``k`` worst factors with their keys and sessions; per session the position sigma from the marginals;
and the disconnected parts of the graph. The same on a map file (``graph-info``, also the joint graph
after ``extend-map``) and on a localization run's own iSAM2 graph (``localize --out RUN``).

Factor types: ``prior``, ``odometry`` (between two keyframes of one session), ``map_match`` (between
sessions), ``gps`` and ``height`` (a GPSFactor with >= 100 m x/y sigmas: the map-height prior).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import gtsam
import numpy as np


def keys_of(obj) -> list[int]:
    """The keys of a gtsam factor or Values (a method there, not a dict view)."""
    return [int(k) for k in obj.keys()]  # noqa: SIM118


def key_name(key: int) -> str:
    return gtsam.Symbol(key).string()


def key_letter(key: int) -> str:
    return chr(gtsam.Symbol(key).chr())


def _base_model(f) -> gtsam.noiseModel.Base:
    m = f.noiseModel()
    return m.noise() if isinstance(m, gtsam.noiseModel.Robust) else m


def factor_type(f) -> str:
    keys = list(f.keys())
    if isinstance(f, gtsam.PriorFactorPose3):
        return "prior"
    if isinstance(f, gtsam.GPSFactor):
        sig = np.asarray(_base_model(f).sigmas()) if hasattr(_base_model(f), "sigmas") else np.ones(3)
        return "height" if sig[0] >= 100.0 else "gps"
    if isinstance(f, gtsam.BetweenFactorPose3) and len(keys) == 2:
        return "odometry" if key_letter(keys[0]) == key_letter(keys[1]) else "map_match"
    return type(f).__name__


def residuals(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> list[dict]:
    """One dict per factor whose keys all have values: index, type, keys (names), chi2."""
    out = []
    for i in range(graph.size()):
        f = graph.at(i)
        if f is None or not hasattr(f, "unwhitenedError"):
            continue
        keys = list(f.keys())
        if not all(values.exists(k) for k in keys):
            continue
        w = np.asarray(_base_model(f).whiten(np.asarray(f.unwhitenedError(values))))
        out.append({"index": i, "type": factor_type(f), "keys": [key_name(k) for k in keys],
                    "chi2": float(w @ w)})
    return out


def components(graph: gtsam.NonlinearFactorGraph, keys: list[int]) -> dict:
    """Connected parts of the graph (keys linked by factors with two or more keys): count, sizes
    (largest first, at most 20), and how many are held by no unary factor (prior, GPS: floating)."""
    parent = {k: k for k in keys}

    def find(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    anchored: set[int] = set()
    for i in range(graph.size()):
        f = graph.at(i)
        if f is None:
            continue
        ks = [k for k in keys_of(f) if k in parent]
        if len(ks) == 1 and factor_type(f) != "height":
            anchored.add(ks[0])
        for a, b in itertools.pairwise(ks):
            ra, rb = find(a), find(b)
            if ra != rb:
                parent[ra] = rb
    groups: dict[int, list[int]] = {}
    for k in keys:
        groups.setdefault(find(k), []).append(k)
    floating = sum(1 for g in groups.values() if not any(k in anchored for k in g))
    sizes = sorted((len(g) for g in groups.values()), reverse=True)
    return {"count": len(groups), "sizes": sizes[:20], "floating": floating}


def session_sigmas(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, keys: list[int]
                   ) -> dict[str, dict]:
    """letter -> position sigma (m, sqrt of the trace of the 3x3 position marginal) mean / max over the
    session's keys; {} when the graph cannot be marginalised (under-constrained)."""
    try:
        marg = gtsam.Marginals(graph, values)
    except RuntimeError:
        return {}
    per: dict[str, list[float]] = {}
    for k in keys:
        try:
            cov = np.asarray(marg.marginalCovariance(k))
        except RuntimeError:
            continue
        per.setdefault(key_letter(k), []).append(float(np.sqrt(np.trace(cov[3:, 3:]))))
    return {c: {"keys": len(v), "position_sigma_m_mean": float(np.mean(v)),
                "position_sigma_m_max": float(np.max(v))} for c, v in per.items()}


def diagnose(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, sessions: dict[str, str],
             k: int = 10, marginals: bool = True) -> dict:
    """The diagnostics of ``graph`` at ``values``; ``sessions`` maps key letters to session names.
    JSON keys: ``factor_types.<type>.{count, chi2_mean, chi2_max}``, ``worst[]`` (``type``, ``keys``,
    ``sessions``, ``chi2``), ``session_position_sigma.<letter>`` (name, sigma), ``components``."""
    res = residuals(graph, values)
    types: dict[str, dict] = {}
    for t in sorted({r["type"] for r in res}):
        c = np.array([r["chi2"] for r in res if r["type"] == t])
        types[t] = {"count": len(c), "chi2_mean": float(c.mean()), "chi2_max": float(c.max()),
                    "dof": _dof(t)}
    worst = sorted(res, key=lambda r: -r["chi2"])[:k]
    for w in worst:
        w["sessions"] = [sessions.get(n[0], n[0]) for n in w["keys"]]
        w["gate"] = chi2_gate(_dof(w["type"]))
        w["above_gate"] = bool(w["chi2"] > w["gate"])
    keys = keys_of(values)
    sig = session_sigmas(graph, values, keys) if marginals else {}
    letters = sorted({key_letter(x) for x in keys})
    sess = {c: {"name": sessions.get(c, c), **sig.get(c, {})} for c in letters}
    return {"n_factors": len(res), "factor_types": types, "worst": worst, "session_position_sigma": sess,
            "components": components(graph, keys)}


#: a factor is an outlier when its whitened chi2 lies beyond this quantile of chi2(dof)
OUTLIER_QUANTILE = 0.99


def chi2_gate(dof: int) -> float:
    """The chi2 a factor with ``dof`` degrees of freedom exceeds with probability 1 - OUTLIER_QUANTILE
    when its noise model is right (inf for an unknown factor type: never marked)."""
    if dof <= 0:
        return float("inf")
    from scipy.stats import chi2

    return float(chi2.ppf(OUTLIER_QUANTILE, dof))


def _dof(t: str) -> int:
    return {"prior": 6, "odometry": 6, "map_match": 6, "gps": 3, "height": 3}.get(t, 0)


def format_diagnostics(d: dict) -> str:
    lines = [f"graph: {d['n_factors']} factors, {d['components']['count']} connected parts "
             f"({d['components']['floating']} held by no prior or GPS)"]
    for t, s in d["factor_types"].items():
        lines.append(f"  {t:10s} {s['count']:6d} factors, whitened chi2 mean {s['chi2_mean']:.3g} "
                     f"max {s['chi2_max']:.3g} (dof {s['dof']})")
    for c, s in d["session_position_sigma"].items():
        if "position_sigma_m_mean" in s:
            lines.append(f"  session {c} {s['name']}: position sigma mean "
                         f"{s['position_sigma_m_mean']:.3f} m, max {s['position_sigma_m_max']:.3f} m")
    if d["worst"]:
        lines.append("  worst factors:")
        for w in d["worst"]:
            lines.append(f"    {w['type']:10s} {' - '.join(w['keys'])} ({', '.join(w['sessions'])}): "
                         f"chi2 {w['chi2']:.3g}")
    return "\n".join(lines)


COLOURS = {"odometry": "tab:blue", "map_match": "tab:orange", "gps": "tab:green", "prior": "tab:gray",
           "height": "tab:olive"}


def plot_graph(path: Path, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, diag: dict,
               cloud: np.ndarray | None = None, title: str = "Pose graph") -> None:
    """Top view: the map cloud (grey), keyframes, factors coloured by type (unary ones as dots), and
    the worst factors above their chi2 gate (:func:`chi2_gate`) circled in red, each labelled with its
    type and chi2 in a column beside the plot, a leader line to its circle (labels never overlap)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pos = {k: values.atPose3(k).translation() for k in keys_of(values)}
    fig, ax = plt.subplots(figsize=(9, 8), dpi=110)
    if cloud is not None and len(cloud):
        c = cloud[:: max(1, len(cloud) // 60000)]
        ax.scatter(c[:, 0], c[:, 1], s=0.2, c="0.8", lw=0)
    seen: set[str] = set()
    for i in range(graph.size()):
        f = graph.at(i)
        if f is None:
            continue
        ks = [k for k in keys_of(f) if k in pos]
        t = factor_type(f)
        col = COLOURS.get(t, "k")
        lab = None if t in seen else t
        seen.add(t)
        if len(ks) >= 2:
            a, b = pos[ks[0]], pos[ks[1]]
            ax.plot([a[0], b[0]], [a[1], b[1]], color=col, lw=0.6, alpha=0.7, label=lab)
        elif ks and t in ("gps", "prior"):
            a = pos[ks[0]]
            ax.plot(a[0], a[1], ".", color=col, ms=2, label=lab)
    marked = []
    for w in diag.get("worst", [])[:10]:
        gate = chi2_gate(_dof(w["type"]))
        ks = [k for k in keys_of(graph.at(w["index"])) if k in pos]
        if w["chi2"] > gate and ks:
            marked.append((np.mean([pos[k] for k in ks], axis=0), w, gate))
    marked.sort(key=lambda m: -m[0][1])  # top to bottom, as the label column reads
    for i, (p, w, gate) in enumerate(marked):
        ax.plot(p[0], p[1], "o", mfc="none", mec="red", ms=10)
        ax.annotate(f"{w['type']} chi2 {w['chi2']:.3g} (gate {gate:.3g})", p[:2],
                    xytext=(1.02, 1.0 - (i + 0.5) / max(len(marked), 10)), textcoords="axes fraction",
                    fontsize=6, color="red", va="center",
                    arrowprops={"arrowstyle": "-", "color": "red", "lw": 0.4})
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")  # the label column lies right of the axes
    plt.close(fig)


def to_values(poses: dict[int, np.ndarray]) -> gtsam.Values:
    v = gtsam.Values()
    for k, T in poses.items():
        v.insert(int(k), gtsam.Pose3(np.asarray(T, dtype=np.float64)))
    return v


def map_diagnostics(store, cfg, k: int = 10, marginals: bool = True):
    """(diagnostics, factor graph, values) of a map file's graph: every session's keyframes at their
    stored poses with the factors that tie them (:func:`slam_movable.graph.map_factors.map_session_factors`,
    the graph map extension optimises; after ``extend-map`` the joint graph)."""
    from slam_movable.graph.map_factors import map_session_factors

    infos = store.sessions()
    anchored = next((s for s in infos if s.pose_source != "dgps"), infos[0]) if infos else None
    poses, graph, _ = map_session_factors(store, cfg, anchored)
    values = to_values(poses)
    names = {s.letter: s.name for s in infos}
    return diagnose(graph, values, names, k, marginals), graph, values
