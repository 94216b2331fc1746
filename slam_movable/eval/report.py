"""``docs/RESULTS.md`` generated from the experiments' data: ``table1.json`` and ``map_extension.json``
(as ``slam-movable experiment table1`` / ``map-extension`` write them) in a results folder, with their
PNGs and an optional ``notes.json`` (``{"01/06": "what made the difference ..."}``, written by hand
after reading the run folders; ``"_context"``: a paragraph on how and when the data was made).
``worlds_table1.json`` / ``worlds_map_extension.json`` / ``spread.json``: the summaries over worlds
and the spread between two runs (:func:`worlds_lines`), first.
``table1_seed<N>.json``: Table I on a world of another seed (a benchmark simulated with ``--seed N``),
each with its table, its targets and the note ``"_seed<N>"``; ``"_roles"`` names what each world was
for (``{"4101": "tuned on"}``; default: never tuned on).
Deterministic: the same files give the same Markdown (a test checks
that the committed RESULTS.md matches the committed data).
"""

from __future__ import annotations

import json
from pathlib import Path

from slam_movable.errors import DataError

#: the issue's targets on the simulated benchmark, whole sequences
TARGET_MAE_AFTER_M = 0.20
TARGET_ACCEPTED_ERROR_M = 1.0
TARGET_FIRST_RELOC = 10
TARGET_EXTENSION_FITNESS = 0.05
TARGET_EXTENSION_IMPROVEMENT_PCT = 50.0
TARGET_EXTENSION_SESSION_MAE_M = 0.20
#: over worlds: Filtered beats Full on at least this share of the pairs of every world (10 / 11), and on
#: every pair on the mean over worlds
TARGET_BEATS_FULL_PER_WORLD = 10 / 11



def label(t: dict, key: str) -> str:
    """A method's name as the table that ran it wrote it (``methods``: eval.experiments.METHODS)."""
    return (t.get("methods") or {}).get(key, key)


def _f(v, spec: str = ".3f") -> str:
    return "–" if v is None else format(v, spec)


def _load(path: Path) -> dict | None:
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: not readable JSON ({exc})") from exc


def table_markdown(t: dict) -> list[str]:
    """Table I as markdown rows (the one renderer: table1.md and docs/RESULTS.md). The localizing
    methods (all but odometry) also show ``z MAE``, the mean |z| error of the same frames as MAE
    ("–" in a table made before it was measured)."""
    methods = t["method_keys"]
    head = ["GT-Map", "seq"]
    for k in methods:
        cols = ["1st_r", "MAE"] if k == "odometry" else ["#_r", "1st_r", "MAE", "MAE after 1st_r", "z MAE"]
        head += [f"{label(t, k)}: {c}" for c in cols]
    head += ["impr. vs Full", "impr. vs LeGO-LOAM"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in t["rows"]:
        row = [r["map"], r["sequence"]]
        for k in methods:
            c = r.get(k) or {}
            vals = [_f(c.get("first_reloc"), "d"), _f(c.get("mae"))] if k == "odometry" else [
                _f(c.get("n_reloc"), "d"), _f(c.get("first_reloc"), "d"), _f(c.get("mae")),
                _f(c.get("mae_after_first_reloc")), _f(c.get("mae_z"))]
            row += vals
        row += [_pct(r.get("improvement_vs_full_pct")), _pct(r.get("improvement_vs_odometry_pct"))]
        lines.append("| " + " | ".join(row) + " |")
    for m in t.get("means", []):
        row = [m["map"], "**mean**"]
        for k in methods:
            mk = m.get(k) or {}
            row += ["", _f(mk.get("mae"))] if k == "odometry" else ["", "", _f(mk.get("mae")), "",
                                                                     _f(mk.get("mae_z"))]
        row += [_pct(m.get("improvement_vs_full_pct")), _pct(m.get("improvement_vs_odometry_pct"))]
        lines.append("| " + " | ".join(row) + " |")
    return lines


def _pct(v) -> str:
    return "–" if v is None else f"{v:.1f} %"


def targets(t: dict, ext: dict | None, extension: bool = True) -> list[str]:
    """The issue's targets, each with what the data says and the pairs / runs that miss it."""
    rows = t["rows"]
    done = [r for r in rows if (r.get("filtered") or {}).get("mae") is not None
            and (r.get("full") or {}).get("mae") is not None]
    beats = [r for r in done if r["filtered"]["mae"] < r["full"]["mae"]]
    miss = [f"{r['map']}/{r['sequence']}" for r in done if r not in beats]
    out = [f"- Filtered beats Full: **{len(beats)} / {len(done)}** pairs with both runs (target 11 / 11)"
           + (f"; not on {', '.join(miss)}" if miss else "")]
    maes = [(r, (r.get("filtered") or {}).get("mae_after_first_reloc")) for r in rows]
    after = [(r, v) for r, v in maes if v is not None]
    bad = [f"{r['map']}/{r['sequence']} ({v:.3f} m)" for r, v in after if v > TARGET_MAE_AFTER_M]
    out.append(f"- Filtered MAE after the initial pose <= {TARGET_MAE_AFTER_M:.2f} m: "
               f"**{len(after) - len(bad)} / {len(after)}** pairs"
               + (f"; missed on {', '.join(bad)}" if bad else ""))
    runs = [(r, k, r[k]) for r in rows for k in t["method_keys"] if r.get(k)]
    known = [(r, k, c) for r, k, c in runs if c.get("accepted_over_1m") is not None]
    off = [f"{r['map']}/{r['sequence']} {k} ({c['accepted_over_1m']} frames, "
           f"max {c['accepted_error_max_m']:.2f} m)" for r, k, c in known if c["accepted_over_1m"] > 0]
    out.append(f"- No accepted pose more than {TARGET_ACCEPTED_ERROR_M:.0f} m off (3D error): "
               f"**{len(known) - len(off)} / {len(known)}** runs clean"
               + (f"; off in {'; '.join(off)}" if off else ""))
    starts = [(r, k, c) for r, k, c in runs if c.get("first_overlap") == 0]
    late = [f"{r['map']}/{r['sequence']} {k} (1st_r {_f(c.get('first_reloc'), 'd')})" for r, k, c in starts
            if c.get("first_reloc") is None or c["first_reloc"] > TARGET_FIRST_RELOC]
    out.append(f"- 1st_r <= {TARGET_FIRST_RELOC} where the start overlaps the map: "
               f"**{len(starts) - len(late)} / {len(starts)}** runs"
               + (f"; late in {'; '.join(late)}" if late else ""))
    if not extension:
        return out
    if ext is not None:
        res = ext.get("results", {})
        fit = (res.get("learned") or {}).get("fitness")
        full = (res.get("none") or {}).get("fitness")
        imp = ext.get("improvement_pct")
        ok = fit is not None and fit <= TARGET_EXTENSION_FITNESS and imp is not None and \
            imp >= TARGET_EXTENSION_IMPROVEMENT_PCT
        out.append(f"- Map extension fitness <= {TARGET_EXTENSION_FITNESS} m^2 and >= "
                   f"{TARGET_EXTENSION_IMPROVEMENT_PCT:.0f} % under unfiltered: filtered {_f(fit, '.4f')}, "
                   f"unfiltered {_f(full, '.4f')}, improvement {_pct(imp)}: **{'met' if ok else 'missed'}**")
    else:
        out.append("- Map extension: not run yet (no map_extension.json)")
    return out


def pair_lines(t: dict, notes: dict) -> list[str]:
    out = []
    for r in t["rows"]:
        pair = f"{r['map']}/{r['sequence']}"
        folder = f"runs/map{r['map']}/seq{r['sequence']}/"
        parts = []
        for k in t["method_keys"]:
            c = r.get(k) or {}
            if c.get("mae") is None:
                continue
            ev = [f"{c[e]} {e.replace('_', ' ')}" for e in ("integrity_lost", "reinitialised", "ambiguous")
                  if c.get(e)]
            parts.append(f"{label(t, k)} MAE {_f(c.get('mae'))} m (1st_r "
                         f"{_f(c.get('first_reloc'), 'd')}, #_r {_f(c.get('n_reloc'), 'd')}"
                         + (f"; {', '.join(ev)}" if ev else "") + ")")
        note = notes.get(pair, "")
        out.append(f"- **{pair}** (`{folder}<method>/`): " + "; ".join(parts) + (f". {note}" if note else ""))
    return out


def extension_lines(ext: dict) -> list[str]:
    labels = {"none": "Reloc. Full (unfiltered)", "learned": "Ours (filtered)",
              "oracle": "Oracle (upper bound)"}
    lines = [f"Sequences {', '.join(ext.get('sequences', []))} in day order, jointly optimised; frames per "
             f"sequence: {ext.get('frames') or 'all'}.", "",
             "| method | fitness (m^2) | keyframe MAE per session (m) |", "|---|---|---|"]
    for f, res in ext.get("results", {}).items():
        per = ", ".join(f"{s['sequence']}: {_f(s.get('mae'))}" for s in res.get("sessions", []))
        lines.append(f"| {labels.get(f, f)} | {_f(res.get('fitness'), '.4f')} | {per} |")
    lines += ["", f"Improvement filtered vs unfiltered: {_pct(ext.get('improvement_pct'))} (paper: 0.26 -> "
              "0.13 m^2, 50 %)."]
    return lines


def spread_lines(sp: dict) -> list[str]:
    """What ``tools/table_spread.py``'s ``spread.json`` says: per method how far the table moved
    between two runs whose GT-Maps differ by noise, and the verdicts that flipped."""
    lines = []
    for m, v in sp.get("summary", {}).items():
        lines.append(f"- {m}: MAE moved by at most {v['d_mae_max']:.4f} m ({v['worst_pair']}), median "
                     f"{v['d_mae_median']:.4f} m; after the initial pose at most "
                     f"{v['d_mae_after_max']:.4f} m, "
                     f"median {v['d_mae_after_median']:.4f} m; {v['pairs_bit_identical']} / {v['pairs']} "
                     f"pairs unchanged")
    flips = sp.get("filtered_beats_full_flips", [])
    which = ": " + ", ".join(flips) if flips else ""
    lines.append(f"- 'Filtered beats Full' flips on {len(flips)} pair(s){which}")
    return lines


def worlds_lines(results: Path, notes: dict) -> list[str]:
    """The claim over worlds, first in docs/RESULTS.md: ``worlds_table1.json`` (the summary of
    ``experiment table1`` over worlds), ``worlds_map_extension.json`` (of ``experiment map-extension``)
    and ``spread.json`` (tools/table_spread.py) of the results folder, each world's role from
    ``notes["_roles"]`` (seed -> "tuned on" / "never tuned on"); nothing when there is no summary."""
    from slam_movable.eval.worlds import extension_summary_body, summary_body

    tw = _load(results / "worlds_table1.json")
    ew = _load(results / "worlds_map_extension.json")
    sp = _load(results / "spread.json")
    if tw is None and ew is None:
        return []
    roles = notes.get("_roles") or {}
    lines = ["## The claim over worlds", ""]
    if notes.get("_worlds"):
        lines += [notes["_worlds"], ""]
    if tw is not None:
        lines += [f"Table I over worlds: `{tw.get('command', '')}`; {tw.get('date_utc', '')}; frames per "
                  f"sequence: {tw.get('frames') or 'all'}. Roles: "
                  + "; ".join(f"seed {w['seed']}: {roles.get(str(w['seed']), 'never tuned on')}"
                              for w in tw["worlds"]) + ".", "", *summary_body(tw, "###"), ""]
    if ew is not None:
        lines += ["### Multi-day map extension over worlds", "",
                  f"Command: `{ew.get('command', '')}`; {ew.get('date_utc', '')}.", "",
                  *extension_summary_body(ew), ""]
    if sp is not None:
        lines += ["### The spread between two runs (what a difference must beat)", "",
                  f"`{sp.get('command', '')}`; {sp.get('date_utc', '')}: every GT-Map keyframe of the "
                  f"reference table `{sp.get('ref', '')}` moved by N(0, {sp.get('sigma_m', 0):g} m) per "
                  "axis, the same runs again (two machines' first-day maps differ by about that much).",
                  "", *spread_lines(sp), ""]
    return lines


def render(results: Path) -> str:
    """The Markdown of ``results`` (a folder with table1.json, map_extension.json, PNGs, notes.json):
    the summary (the targets) and the tables first, the per-pair notes, then the provenance."""
    results = Path(results)
    t = _load(results / "table1.json")
    if t is None:
        raise DataError(f"{results}: no table1.json (run slam-movable experiment table1 and copy it here)")
    ext = _load(results / "map_extension.json")
    notes = _load(results / "notes.json") or {}
    rel = results.name
    lines = ["# Results: the paper's experiments, whole sequences", "",
             *worlds_lines(results, notes),
             f"Simulated HDL-64E parking lot (world `{t.get('data', '')}`), every sequence at full length; "
             "the targets, as the data says:", "", *targets(t, ext), "",
             "## Table I: re-localization in dynamic environments (Sec. IV-B)", "",
             "MAE = online mean position error (m) vs DGPS over the frames with a pose; 1st_r = frame of the "
             "initial pose; #_r = frames with an accepted map match; MAE after 1st_r = from the initial pose "
             "on; z MAE = mean |z| error (m) of the frames of MAE (x/y and z apart in table1.json: "
             "`mae_xy`, `mae_z`, `z_error_max`, also `..._after_first_reloc`; '–': not measured when the "
             "table was made). Frames before any pose (no GPS fix, no map match) are left out and counted in "
             "`frames_without_pose` of table1.json.", "", *table_markdown(t)]
    if t.get("missing"):
        lines += ["", "Not run (yet): " + ", ".join(f"{m}/{s} {k}" for m, s, k in t["missing"])]
    if (results / "table1_mae.png").exists():
        lines += ["", f"![Table I MAE]({rel}/table1_mae.png)"]
    lines += ["", "## Multi-day map extension (Sec. IV-C)", ""]
    if ext is None:
        lines.append("Not run yet (no map_extension.json).")
    else:
        lines += extension_lines(ext)
        for png in sorted(p.name for p in results.glob("map_extension*.png")):
            lines += ["", f"![{png}]({rel}/{png})"]
    others = sorted(results.glob("table1_seed*.json"))
    roles = notes.get("_roles") or {}  # seed -> what the world was for ("tuned on", "never tuned on")
    for other in others:
        seed = other.stem.removeprefix("table1_seed")
        o = _load(other) or {}
        lines += ["", f"## Table I on the world of seed {seed} ({roles.get(seed, 'never tuned on')})", "",
                  f"Command: `{o.get('command', '')}`; {o.get('date_utc', '')}; data `{o.get('data', '')}`; "
                  f"frames per sequence: {o.get('frames') or 'all'}.", "", *table_markdown(o)]
        if o.get("missing"):
            lines += ["", "Not run (yet): " + ", ".join(f"{m}/{s} {k}" for m, s, k in o["missing"])]
        lines += ["", "Targets:", "", *targets(o, None, extension=False)]
    lines += ["", "## Per pair: what made the difference", "",
              "Run folders are under the table's output folder (the command below); each holds "
              "`metrics.json` (with `integrity` and `states`), `relocalization.csv` (every hypothesis test "
              "and integrity event), `graph_diagnostics.json`, `error.png`, `graph.png`.", "",
              *pair_lines(t, notes)]
    lines += ["", "## Provenance", "",
              f"Generated by `slam-movable experiment report` from `{rel}/table1.json` and "
              f"`{rel}/map_extension.json` (and `{rel}/notes.json`, the notes written by hand); do not edit "
              "by hand: `tests/test_results_report.py` checks that this file matches them. The 150-frame "
              "table of docs/experiments.md (`--frames 150`) is the quick mode, not the result.", "",
              f"- Table I: `{t.get('command', '')}`; {t.get('date_utc', '')}; frames per sequence: "
              f"{t.get('frames') or 'all'}; map frames: {t.get('map_frames') or 'all'}."]
    if ext is not None:
        lines.append(f"- Map extension: `{ext.get('command', '')}`; {ext.get('date_utc', '')}.")
    for key, what in (("_context", "Table I"), ("_map_extension", "Map extension"),
                      *((f"_seed{o.stem.removeprefix('table1_seed')}",
                         f"Seed {o.stem.removeprefix('table1_seed')}") for o in others)):
        if notes.get(key):
            lines += ["", f"**{what}.** {notes[key]}"]
    return "\n".join(lines) + "\n"


def write_report(results: Path, out: Path) -> str:
    text = render(results)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    return text
