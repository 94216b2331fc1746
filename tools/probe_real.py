"""Probes of why the learned filter misses objects on the real KITTI object frames (docs/lab/sim-to-real.md,
"The simulator's own shortcuts"). Figures printed, ``--json PATH`` writes them. Not a test; skips with
a note when the real frames (``../shared/real/kitti-object-dev`` beside the checkout) are absent.

    .venv/bin/python tools/probe_real.py context [--fv F --bev B] [--frame 0]
    .venv/bin/python tools/probe_real.py transplant [--fv F --bev B] [--seed 109] [--pairs 8]
    .venv/bin/python tools/probe_real.py rows
    .venv/bin/python tools/probe_real.py neighbourhood [--fv F --bev B] [--frame 0]
    .venv/bin/python tools/probe_real.py views [--fv F --bev B] [--frame 0] [--config C] --png OUT.png

``context``: the real frame ``--frame`` changed one way at a time (the ground's reflectivity set to the
simulator's 0.08, every reflectivity scaled by 0.4 or set to 0, a share of the movable points'
returns set to 0) and each change's mean p_FV / p_BEV on the movable points and the static points
the filter removes.
``transplant``: the real frame's movable points (one object: frame 000000's pedestrian) moved into
simulated street scenes (world ``--seed`` cast with ``sim.street``) at the place of a simulated walker
7-13 m away, and those walkers moved into the real frame at the real object's place (its own points
taken out): mean p_BEV of the moved points both ways. Moved points carry no ring, so the front view
does not see them in a simulated scan.
``rows``: the front view's rows and columns on real and simulated scans: the share of returns that
share a pixel, how full the rows are, the elevation peaks of the real returns beyond 10 m against
the sensor's table seen from the origin and from the height ``projection.emitter_height`` finds.
``neighbourhood``: the real frame ``--frame`` cut to the points within R of its movable points' centre
(horizontal distance; R = 1.5, 3, 6, 10, 20 m), and with the points 1.5-3.5 m from it taken out: the
mean p_FV / p_BEV of the movable points in each, i.e. whether a view's call on the object is its own
or its scene's.
``views``: a picture of what the filter did to the real frame ``--frame`` (``--png``): a top view of
the points within 25 m (labelled movable, removed, removed but labelled static) and, for each removed
group of >= 30 points (Euclidean clusters at 0.5 m) and each labelled object, its points seen from
above and from two sides, coloured by reflectivity; what each group is, by shape, is for the reader.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import warnings
from collections import Counter
from pathlib import Path

import numpy as np

from slam_movable.config import load_config
from slam_movable.jsonio import write_json


def _filter(cfg, args):
    from slam_movable.segmentation.filter import MovableFilter

    weights = None if args.fv is None and args.bev is None else (args.fv, args.bev)
    if weights is not None and None in weights:
        raise SystemExit("give both --fv and --bev, or neither (the shipped weights)")
    return MovableFilter.from_config(cfg, "learned", weights=weights)


def _real(args):
    from slam_movable.io.detect import open_dataset
    from slam_movable.segmentation.gap import default_real

    root = args.real or default_real()
    if root is None or not Path(root).is_dir():
        return None
    return open_dataset(root)


def _real_frame(args, cfg):
    """(the filter, the real frame ``--frame``, its movable mask), or None without real frames."""
    ds = _real(args)
    if ds is None:
        return None
    f = ds[args.frame]
    return _filter(cfg, args), f, f.movable_mask().astype(bool)


def _means(res, mask: np.ndarray) -> dict:
    """Mean p_FV / p_BEV over the points ``mask`` (NaN where no view sees them) and the share removed."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a view that sees none of them: NaN
        return {"p_fv": float(np.nanmean(res.p_fv[mask])), "p_bev": float(np.nanmean(res.p_bev[mask])),
                "removed": float(res.removed[mask].mean())}


def probe_context(args, cfg) -> dict:
    got = _real_frame(args, cfg)
    if got is None:
        return {"skipped": "no real frames"}
    filt, f, mov = got
    rng = np.random.default_rng(0)
    ground = f.points[:, 2] < -cfg.segmentation.augment.kitti_ground_below_m

    def zero_share(share: float):
        def edit(p: np.ndarray) -> None:
            idx = np.flatnonzero(mov)
            p[idx[rng.random(len(idx)) < share], 3] = 0.0
        return edit

    edits = {"as it is": lambda p: None,
             "ground reflectivity 0.08": lambda p: p.__setitem__((ground, 3), 0.08),
             "reflectivity x 0.4": lambda p: p.__setitem__((slice(None), 3), p[:, 3] * 0.4),
             "no reflectivity": lambda p: p.__setitem__((slice(None), 3), 0.0),
             "movable returns 45 % zero": zero_share(0.45),
             "movable returns 70 % zero": zero_share(0.70)}
    rows = {}
    for name, edit in edits.items():
        pts = f.points.copy()
        edit(pts)
        res = filt(dataclasses.replace(f, points=pts))
        rows[name] = {**_means(res, mov), "static_removed": int(res.removed[~mov].sum())}
        r = rows[name]
        print(f"{name:28s} movable: p_FV {r['p_fv']:.2f} p_BEV {r['p_bev']:.2f} removed {r['removed']:.0%}; "
              f"static points removed {r['static_removed']}")
    return {"frame": str(f.source), "movable_points": int(mov.sum()), "edits": rows}


def probe_neighbourhood(args, cfg) -> dict:
    got = _real_frame(args, cfg)
    if got is None:
        return {"skipped": "no real frames"}
    filt, f, mov = got
    centre = f.points[mov, :2].mean(axis=0)
    d = np.hypot(*(f.points[:, :2] - centre).T)
    cuts = {"whole frame": np.ones(len(f), bool)}
    cuts |= {f"within {r:g} m": d < r for r in (1.5, 3.0, 6.0, 10.0, 20.0)}
    cuts["1.5-3.5 m taken out"] = (d < 1.5) | (d >= 3.5)
    rows = {}
    for name, keep in cuts.items():
        res = filt(f.select(keep))
        rows[name] = {**_means(res, mov[keep]), "points": int(keep.sum()),
                      "static_removed": int(res.removed[~mov[keep]].sum())}
        r = rows[name]
        print(f"{name:22s} {r['points']:6d} points; movable: p_FV {r['p_fv']:.2f} p_BEV {r['p_bev']:.2f} "
              f"removed {r['removed']:.0%}; static points removed {r['static_removed']}")
    return {"frame": str(f.source), "centre_xy_m": [float(c) for c in centre], "cuts": rows}


def probe_views(args, cfg) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from slam_movable.segmentation.filter import euclidean_clusters

    if args.png is None:
        raise SystemExit("views needs --png OUT.png")
    got = _real_frame(args, cfg)
    if got is None:
        return {"skipped": "no real frames"}
    filt, f, mov = got
    res = filt(f)
    xyz, refl = f.points[:, :3], f.points[:, 3]
    groups = []
    for name, mask in (("removed", res.removed), ("labelled movable", mov)):
        idx = np.flatnonzero(mask)
        if len(idx) == 0:
            continue
        lab = euclidean_clusters(xyz[idx].astype(np.float64), 0.5)
        for c in np.unique(lab):
            members = idx[lab == c]
            if len(members) >= 30:
                groups.append((name, members))
    cols = max(len(groups), 1)
    fig = plt.figure(figsize=(3.2 * cols, 13))
    top = fig.add_subplot(4, 1, 1)
    near = np.hypot(xyz[:, 0], xyz[:, 1]) < 25.0
    kinds = [(near & ~res.removed & ~mov, "kept, static", "0.75", 0.3),
             (near & mov & ~res.removed, "labelled movable, kept", "tab:blue", 1.5),
             (near & mov & res.removed, "labelled movable, removed", "tab:green", 1.5),
             (near & ~mov & res.removed, "removed, labelled static", "tab:red", 1.5)]
    for m, label, colour, size in kinds:
        top.scatter(xyz[m, 1], xyz[m, 0], s=size, c=colour, linewidths=0, label=f"{label} ({int(m.sum())})")
    top.invert_xaxis()
    top.set_aspect("equal")
    top.set_xlabel("y (m, left +)")
    top.set_ylabel("x (m, forward)")
    top.legend(loc="upper right", fontsize=7, markerscale=6)
    top.set_title(f"{Path(str(f.source)).name}: what the filter removed")
    rows = []
    for j, (name, members) in enumerate(groups):
        p = xyz[members]
        centre = p.mean(axis=0)
        rows.append({"group": name, "points": len(members), "centre_m": [round(float(c), 2) for c in centre],
                     "labelled_movable": int(mov[members].sum()), "removed": int(res.removed[members].sum())})
        for i, (a, b, what) in enumerate(((1, 0, "top"), (1, 2, "side y-z"), (0, 2, "side x-z"))):
            ax = fig.add_subplot(4, cols, cols * (i + 1) + j + 1)
            ax.scatter(p[:, a], p[:, b], c=refl[members], s=3, cmap="viridis", vmin=0.0, vmax=0.6,
                       linewidths=0)
            ax.set_aspect("equal")
            ax.tick_params(labelsize=6)
            if i == 0:
                ax.set_title(f"{name}\n{len(members)} pts at ({centre[0]:.1f}, {centre[1]:.1f})\n"
                             f"{int(mov[members].sum())} labelled movable", fontsize=7)
            ax.set_xlabel(what, fontsize=7)
    fig.tight_layout()
    args.png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.png, dpi=80)
    plt.close(fig)
    for r in rows:
        print(f"{r['group']:17s} {r['points']:5d} points at {r['centre_m']}: "
              f"{r['labelled_movable']} labelled movable, {r['removed']} removed")
    print(f"wrote {args.png}")
    return {"frame": str(f.source), "png": str(args.png), "groups": rows}


def _with_points(frame, keep: np.ndarray, extra: np.ndarray):
    """``frame``'s points ``keep`` plus ``extra`` (no ring, no label, no time), and the mask of the
    added points."""
    from slam_movable.types import Frame

    pts = np.vstack([frame.points[keep], extra]).astype(np.float32)
    rings = None
    if frame.rings is not None:  # a point without a ring (-1) is not seen by the front view
        rings = np.concatenate([np.asarray(frame.rings, np.int64)[keep], np.full(len(extra), -1)])
    out = Frame(frame.index, frame.stamp, pts, rings=rings, source=frame.source)
    return out, np.r_[np.zeros(int(keep.sum()), bool), np.ones(len(extra), bool)]


def probe_transplant(args, cfg) -> dict:
    from slam_movable import labels as sk
    from slam_movable.segmentation.filter import euclidean_clusters
    from slam_movable.sim.training_frames import sim_frames

    got = _real_frame(args, cfg)
    if got is None:
        return {"skipped": "no real frames"}
    filt, real, rm = got
    obj = real.points[rm]
    centre = obj[:, :2].mean(axis=0)
    at_home = _means(filt(real), rm)
    print(f"real object where it is ({int(rm.sum())} points): p_FV {at_home['p_fv']:.2f} "
          f"p_BEV {at_home['p_bev']:.2f}")
    street = cfg.replace("sim", street=cfg.sim.street.model_copy(update={"enabled": True}))
    items = [(args.seed, s, int(k)) for s in ("02", "04", "06") for k in np.linspace(20, 330, 8)]
    pairs = []
    for fr in sim_frames(street, items):
        sem = sk.semantic(fr.labels)
        people = np.isin(sem, [sk.PERSON, sk.MOVING_PERSON])
        if people.sum() < 150:
            continue
        ids = np.flatnonzero(people)
        lab = euclidean_clusters(fr.xyz[people], 0.5)
        for c in np.unique(lab):
            m = np.zeros(len(fr), bool)
            m[ids[lab == c]] = True
            r = float(np.hypot(*fr.xyz[m, :2].mean(axis=0)))
            if not (7.0 < r < 13.0 and m.sum() > 150):
                continue
            in_sim = _means(filt(fr), m)
            walker = fr.points[m].copy()  # the simulated walker, feet on the real object's feet
            walker[:, :2] += centre - walker[:, :2].mean(axis=0)
            walker[:, 2] += obj[:, 2].min() - walker[:, 2].min()
            f2, added = _with_points(real, ~rm, walker)
            sim_in_real = _means(filt(f2), added)
            moved = obj.copy()  # the real object at the walker's place
            moved[:, :2] += fr.points[m, :2].mean(axis=0) - centre
            moved[:, 2] += fr.points[m, 2].min() - moved[:, 2].min()
            f3, added = _with_points(fr, ~m, moved)
            real_in_sim = _means(filt(f3), added)
            pairs.append({"walker_range_m": r, "walker_points": int(m.sum()), "walker_in_sim": in_sim,
                          "walker_in_real": sim_in_real, "real_object_in_sim": real_in_sim})
            print(f"walker at {r:4.1f} m ({int(m.sum())} points): p_BEV in its scene {in_sim['p_bev']:.2f}, "
                  f"in the real scene {sim_in_real['p_bev']:.2f}; the real object in its scene "
                  f"{real_in_sim['p_bev']:.2f}")
            if len(pairs) >= args.pairs:
                break
        if len(pairs) >= args.pairs:
            break
    return {"frame": str(real.source), "real_object_at_home": at_home, "pairs": pairs}


def _pixels(grid, frame) -> dict:
    proj = grid.project(frame)
    valid = proj.image[0] > 0
    cols = np.flatnonzero(valid.any(axis=0))
    rows = valid[:40][:, cols]
    idx = proj.index[proj.index >= 0]
    return {"returns_sharing_a_pixel": float(1.0 - len(np.unique(idx)) / max(len(idx), 1)),
            "row_fill_0_40": float(rows.mean()) if rows.size else 0.0}


def probe_rows(args, cfg) -> dict:
    from scipy.signal import find_peaks

    from slam_movable.segmentation.projection import FrontViewGrid, emitter_height
    from slam_movable.sim.training_frames import spread_frames

    out: dict = {}
    table = np.asarray(cfg.sensor.elevations_deg)
    now = FrontViewGrid.from_config(cfg)
    before = dataclasses.replace(now, column_offset=0.0, emitter_search_m=(0.0, 0.0))
    sim = spread_frames(cfg, 555, "03", 2)
    out["sim_with_rings"] = {name: [_pixels(g, f) for f in sim] for name, g in
                             (("columns_on_edges", before), ("columns_centred", now))}
    for name, v in out["sim_with_rings"].items():
        print(f"simulated scans, {name}: " + "; ".join(
            f"{x['returns_sharing_a_pixel']:.1%} share a pixel, rows 0-40 {x['row_fill_0_40']:.0%} full"
            for x in v))
    ds = _real(args)
    if ds is None:
        print("no real frames: the rest skipped")
        return out
    frames = [ds[i] for i in range(len(ds))]
    out["real"] = {name: [_pixels(g, f) for f in frames] for name, g in
                   (("origin", before), ("searched_height", now))}
    for name, v in out["real"].items():
        print(f"real scans, rows seen from the {name}: " + "; ".join(
            f"{x['returns_sharing_a_pixel']:.1%} share a pixel" for x in v))
    xyz = np.concatenate([f.xyz for f in frames])
    hd = np.hypot(xyz[:, 0], xyz[:, 1])
    out["emitter_height_m"] = [emitter_height(f.xyz, np.hypot(f.xyz[:, 0], f.xyz[:, 1]), table,
                                              cfg.segmentation.ringless_emitter_height_m) for f in frames]
    print("height the rays seem to leave from, per real frame (m):", np.round(out["emitter_height_m"], 3))
    far = hd > 10.0
    for name, h in (("origin", 0.0), ("searched_height", float(np.median(out["emitter_height_m"])))):
        el = np.degrees(np.arctan2(xyz[far, 2] - h, hd[far]))
        n, edges = np.histogram(el, bins=np.arange(-25.0, 3.0, 0.02))
        centres = 0.5 * (edges[1:] + edges[:-1])
        peaks = centres[find_peaks(n, distance=8, prominence=20)[0]]
        nearest = [int(np.argmin(np.abs(table - p))) for p in peaks]
        count = Counter(nearest)
        span = range(min(nearest), max(nearest) + 1) if nearest else range(0)
        off = [float(p - table[k]) for p, k in zip(peaks, nearest, strict=True)]
        out[f"peaks_from_{name}"] = {
            "height_m": h, "peaks": len(peaks), "range_deg": [float(peaks.min()), float(peaks.max())],
            "rows": [min(nearest), max(nearest)],
            "rows_nearest_two_or_more": sum(count[r] >= 2 for r in span),
            "rows_nearest_none": [r for r in span if count[r] == 0],
            "max_offset_deg": float(np.max(np.abs(off))),
            "above_the_top_laser": int((peaks > table[0] + 0.1).sum())}
        p = out[f"peaks_from_{name}"]
        print(f"elevation peaks of the real returns beyond 10 m, seen from {h:.2f} m: {p['peaks']} between "
              f"{p['range_deg'][0]:.2f} and {p['range_deg'][1]:.2f} deg, up to {p['max_offset_deg']:.2f} deg "
              f"off the table, {p['above_the_top_laser']} above its top laser; of its rows "
              f"{p['rows'][0]}-{p['rows'][1]}, {p['rows_nearest_two_or_more']} nearest to two or more "
              f"peaks, none nearest to {p['rows_nearest_none']}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=["context", "transplant", "rows", "neighbourhood", "views"])
    ap.add_argument("--fv", type=Path, default=None)
    ap.add_argument("--bev", type=Path, default=None)
    ap.add_argument("--real", type=Path, default=None,
                    help="KITTI object folder (default: beside the checkout)")
    ap.add_argument("--frame", type=int, default=0,
                    help="context / transplant / neighbourhood: the real frame")
    ap.add_argument("--seed", type=int, default=109, help="transplant: the simulated street world")
    ap.add_argument("--pairs", type=int, default=8, help="transplant: simulated walkers to swap")
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--png", type=Path, default=None, help="views: the picture to write")
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    probes = {"context": probe_context, "transplant": probe_transplant, "rows": probe_rows,
              "neighbourhood": probe_neighbourhood, "views": probe_views}
    res = probes[args.what](args, cfg)
    if "skipped" in res:
        print(f"skipped: {res['skipped']}")
    if args.json:
        write_json(args.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
