"""The paper's experiments regenerated on a data set with DGPS ground truth (the simulated benchmark):
Table I (re-localization in dynamic environments, Sec. IV-B) and the multi-day map extension (Sec. IV-C).

Table I: for each GT-Map (built from one sequence, DGPS keyframe poses) every other sequence of the
paper's list is localized with each method:

* ``odometry`` -- "LeGO-LOAM": unfiltered map and scans; the initial pose (GPS + the 45 deg ICP sweep),
  then odometry only (no continuous re-localization, no GPS factors);
* ``full`` -- "Reloc. Full": unfiltered map and scans, initial pose + continuous re-localization;
* ``filtered`` -- "Ours (Reloc. Filtered)": the learned filter on the map and on the scans;
* ``oracle`` -- "Oracle filter (upper bound)": the ground-truth labels remove the movable points.

Layout of the output folder ``DIR``: ``maps/map<NN>_<filter>.db`` (each map built once, cached),
``runs/map<NN>/seq<MM>/<method>/`` (the run folder of ``slam-movable localize``), ``table1.md``,
``table1.json``, ``table1.csv``, ``table1_mae.png``. A re-run skips runs whose ``metrics.json`` exists
(with the same frame limit). MAE is the online MAE (m, vs DGPS, no alignment; what the system knew at
each frame).
"""

from __future__ import annotations

import csv
import datetime as _dt
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from slam_movable.config import Config
from slam_movable.errors import ConfigError, DataError
from slam_movable.eval.executor import Executor, Outcome, SerialExecutor, Task, execution_info
from slam_movable.jsonio import clean, write_json

log = logging.getLogger("slam_movable.eval.experiments")


def paper_pairs(cfg: Config) -> dict[str, list[str]]:
    """The paper's Table I pairs, GT-Map sequence -> localized sequences (``paper.table1.pairs``, Sec.
    IV-B: GT-Map 1 from sequence 1 localizes 2..7, GT-Map 2 from sequence 3 localizes 1 and 4..7)."""
    return {m: list(seqs) for m, seqs in cfg.paper.table1.pairs.items()}


@dataclass(frozen=True)
class Method:
    key: str
    label: str
    filter_mode: str  # movable filter on the map and on the scans: none | learned | oracle
    reloc: bool  # continuous re-localization after the initial pose


METHODS: dict[str, Method] = {
    "odometry": Method("odometry", "LeGO-LOAM (odometry only)", "none", False),
    "full": Method("full", "Reloc. Full", "none", True),
    "filtered": Method("filtered", "Ours (Reloc. Filtered)", "learned", True),
    "oracle": Method("oracle", "Oracle filter (upper bound)", "oracle", True),
}


def parse_list(text: str | None, known: list[str] | None = None, what: str = "value") -> list[str] | None:
    """"01,03" -> ["01", "03"] (None stays None); names not in ``known`` are a ConfigError."""
    if text is None:
        return None
    items = [t.strip() for t in text.split(",") if t.strip()]
    if known is not None:
        bad = [t for t in items if t not in known]
        if bad:
            raise ConfigError(f"unknown {what} {', '.join(bad)} (known: {', '.join(known)})")
    return items


def improvement(reference: float | None, ours: float | None) -> float | None:
    """MAE improvement (%) of ``ours`` over ``reference``: 100 (ref - ours) / ref."""
    if reference is None or ours is None or not reference > 0:
        return None
    return 100.0 * (reference - ours) / reference


def _map_path(out: Path, map_seq: str, filter_mode: str, map_frames: int | None) -> Path:
    from slam_movable.eval.batch import map_file

    return map_file(out / "maps", map_seq, filter_mode, map_frames)


def ensure_map(data: Path, map_seq: str, filter_mode: str, out: Path, cfg: Config,
               map_frames: int | None = None) -> Path:
    """The GT-Map of ``map_seq`` with ``filter_mode``, built once (written to a temporary file and
    renamed, so that an interrupted build never leaves a half map in the cache; file-locked, so that
    processes sharing one output folder build it once)."""
    from slam_movable.eval.batch import build_map_file

    path = _map_path(out, map_seq, filter_mode, map_frames)
    build_map_file(data, map_seq, filter_mode, path, cfg, map_frames)
    return path


def run_one(data: Path, map_path: Path, seq: str, method: Method, run_dir: Path, cfg: Config,
            frames: int | None) -> dict:
    """Localize ``seq`` in ``map_path`` with ``method``; writes the run folder, returns its metrics."""
    from slam_movable.eval.run_folder import write_run
    from slam_movable.io import FirstFrames, open_dataset
    from slam_movable.io.rings import scan_layout
    from slam_movable.loops.localization import localize
    from slam_movable.mapping.prior_map import PriorMap
    from slam_movable.mapping.store import MapStore

    ds = FirstFrames(open_dataset(data, sequence=seq, sensor=cfg.sensor), frames)
    with MapStore(map_path) as store:
        prior = PriorMap.for_localization(store, cfg)
    res = localize(ds, prior, cfg, method.filter_mode, show_progress=False, reloc=method.reloc)
    return write_run(run_dir, res, cfg, prior, {
        "run": f"seq {seq} in map {map_path.name}, {method.label}", "filter": method.filter_mode,
        "map": str(map_path), "sequence": seq, "method": method.key, "reloc": method.reloc,
        "frames_limit": frames, "scans": scan_layout(ds)})


def localize_job(map_path: Path, data: Path, seq: str, method: Method, run_dir: Path, cfg: Config,
                 frames: int | None) -> dict:
    """One Table I run as an executor task (the map path first: it may be a map build's result)."""
    return run_one(data, Path(map_path), seq, method, run_dir, cfg, frames)


def _cached(metrics_path: Path, frames: int | None) -> dict | None:
    if not metrics_path.exists():
        return None
    try:
        m = json.loads(metrics_path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return m if m.get("frames_limit", "absent") == frames else None


def check_table1_args(cfg: Config, maps: list[str] | None, methods: list[str] | None
                      ) -> tuple[list[str], list[str]]:
    """``maps`` (default the paper's 01 and 03) and ``methods`` (default all), each checked: a
    ConfigError names one the paper (or :data:`METHODS`) does not have."""
    pairs_of = paper_pairs(cfg)
    maps = maps or list(pairs_of)
    methods = methods or list(METHODS)
    for m in maps:
        if m not in pairs_of:
            raise ConfigError(f"--maps: the paper's GT-Maps are {', '.join(pairs_of)}, not '{m}'")
    for k in methods:
        if k not in METHODS:
            raise ConfigError(f"--methods: unknown method '{k}' (known: {', '.join(METHODS)})")
    return maps, methods


def table1_pairs(cfg: Config, maps: list[str], sequences: list[str] | None) -> list[tuple[str, str]]:
    """(GT-Map, localized sequence) of the paper's list for ``maps``, restricted to ``sequences``."""
    pairs_of = paper_pairs(cfg)
    return [(m, s) for m in maps for s in pairs_of[m] if sequences is None or s in sequences]


class Table1Run:
    """One Table I to run or resume in ``out``: its executor tasks (:attr:`tasks`; the runs whose
    ``metrics.json`` exists are taken as they are), what to do as each ends (:meth:`done`: rewrites
    the table files), and the table (:meth:`tabulate`). :func:`table1` runs one;
    :func:`slam_movable.eval.worlds.table1_worlds` runs the tasks of several worlds on one executor.
    ``name``: the world, in the progress messages. Arguments as :func:`table1`."""

    def __init__(self, data: Path, out: Path, cfg: Config, maps: list[str] | None = None,
                 sequences: list[str] | None = None, methods: list[str] | None = None,
                 frames: int | None = None, map_frames: int | None = None, command: str = "",
                 report_only: bool = False, executor: Executor | None = None, name: str = ""):
        from slam_movable.io import open_dataset

        maps, methods = check_table1_args(cfg, maps, methods)
        data = Path(data)
        if not data.exists():
            raise DataError(f"{data}: no such data set")
        self.pairs = table1_pairs(cfg, maps, sequences)
        for m, s in self.pairs:  # fail before hours of work, not after
            open_dataset(data, sequence=m)
            open_dataset(data, sequence=s)
        out.mkdir(parents=True, exist_ok=True)
        self.data, self.out, self.methods, self.command = data, out, methods, command
        self.frames, self.map_frames, self.name = frames, map_frames, name
        self.jobs = [(m, s, METHODS[k]) for m, s in self.pairs for k in methods]
        self.results: dict[tuple[str, str, str], dict] = {}
        self.errors: dict[tuple[str, str, str], str] = {}
        self.executor = executor or SerialExecutor()
        self.t_start = time.perf_counter()
        self.tasks: list[Task] = []
        for map_seq, seq, method in self.jobs:
            run_dir = out / "runs" / f"map{map_seq}" / f"seq{seq}" / method.key
            cached = _cached(run_dir / "metrics.json", frames)
            if cached is not None:
                self.results[(map_seq, seq, method.key)] = cached
            elif not report_only:
                self.tasks += _run_tasks(self.tasks, data, out, cfg, map_seq, seq, method, run_dir, frames,
                                         map_frames)

    @property
    def n_runs(self) -> int:
        """The localization runs among :attr:`tasks` (the others build maps)."""
        return sum(1 for t in self.tasks if t.key.startswith("run "))

    def tabulate(self) -> dict:
        """The table so far, written to ``out`` (table1.md/.json/.csv, table1_mae.png) and returned."""
        table = build_table(self.pairs, self.methods, self.results)
        missing = [[m, s, k.key] + ([self.errors[(m, s, k.key)]] if (m, s, k.key) in self.errors else [])
                   for m, s, k in self.jobs if (m, s, k.key) not in self.results]
        table.update(command=self.command,
                     date_utc=_dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
                     data=str(self.data), frames=self.frames, map_frames=self.map_frames, missing=missing,
                     execution=execution_info(self.executor, time.perf_counter() - self.t_start))
        write_table(self.out, table)
        return table

    def done(self, task: Task, o: Outcome, bar: Any) -> None:
        """One of :attr:`tasks` ended: keep its result (or error), say so on ``bar`` (tqdm), rewrite
        the table (after a run; a map build only says when it failed)."""
        keep_traceback(self.out, task, o)
        who = f"{self.name}: " if self.name else ""
        if not task.key.startswith("run "):
            if not o.ok:
                bar.write(f"{who}{task.key}: FAILED: {o.error}")
            return
        map_seq, seq, key = task.key.split()[1:]
        bar.update(1)
        if o.error is None:  # o.ok
            res = o.value
            self.results[(map_seq, seq, key)] = res
            bar.write(f"{who}map {map_seq} seq {seq} {key:9s}: 1st_r {res['first_reloc']}, "
                      f"#_r {res['n_reloc']}, MAE {_fmt(res['mae_online'])} m, {res['fps']:.1f} fps")
        else:
            self.errors[(map_seq, seq, key)] = o.error
            bar.write(f"{who}map {map_seq} seq {seq} {key:9s}: FAILED: {o.error}")
        self.tabulate()


def table1(data: Path, out: Path, cfg: Config, maps: list[str] | None = None,
           sequences: list[str] | None = None, methods: list[str] | None = None, frames: int | None = None,
           map_frames: int | None = None, command: str = "", progress: bool = True,
           report_only: bool = False, executor: Executor | None = None) -> dict:
    """Run (or resume) Table I and write ``table1.{md,json,csv}`` and ``table1_mae.png`` under ``out``
    (rewritten after every run, so that an interrupted run leaves the table so far).

    ``maps``: GT-Map sequences (default the paper's 01 and 03); ``sequences``: restrict the localized
    sequences (default the paper's list per map); ``frames``: localize only the first N frames of each
    sequence; ``map_frames``: build the maps from the first N frames (default all); ``report_only``: run
    nothing, tabulate the runs already in ``out`` (missing ones left empty); ``executor``: where the
    map builds and runs execute (default serial, in this process; :mod:`slam_movable.eval.executor`).
    A run that fails is listed in ``missing`` with its error, the others finish. Returns the table as
    a dict (what ``table1.json`` holds)."""
    job = Table1Run(data, out, cfg, maps, sequences, methods, frames, map_frames, command, report_only,
                    executor)
    bar = tqdm(total=job.n_runs, desc="table1", unit=" run", disable=not progress, dynamic_ncols=True)
    job.executor.run(job.tasks, lambda task, o: job.done(task, o, bar))
    bar.close()
    return job.tabulate()


def keep_traceback(out: Path, task: Task, o: Outcome) -> Path | None:
    """A failed task's whole traceback in ``out/failed/<task key>.txt`` (the table keeps one line)."""
    if o.ok or not o.traceback:
        return None
    path = out / "failed" / (task.key.replace(" ", "_") + ".txt")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"{o.error}\n\n{o.traceback}")
    return path


def _run_tasks(scheduled: list[Task], data: Path, out: Path, cfg: Config, map_seq: str, seq: str,
               method: Method, run_dir: Path, frames: int | None, map_frames: int | None) -> list[Task]:
    """The task of one run, preceded by the build of its map unless the map exists or is scheduled."""
    from slam_movable.eval.batch import build_map_file

    cpus = cfg.execution.cpus_per_task
    map_path = _map_path(out, map_seq, method.filter_mode, map_frames)
    map_key = f"map {map_seq} {method.filter_mode}"
    run_key = f"run {map_seq} {seq} {method.key}"
    args = (data, seq, method, run_dir, cfg, frames)
    if map_path.exists():
        return [Task(run_key, localize_job, (map_path, *args), cpus.localize)]
    new = []
    if not any(t.key == map_key for t in scheduled):
        build = (data, map_seq, method.filter_mode, map_path, cfg, map_frames)
        new.append(Task(map_key, build_map_file, build, cpus.build_map))
    return [*new, Task(run_key, _localize_after_map, args, cpus.localize, after=(map_key,))]


def _localize_after_map(built: dict, data: Path, seq: str, method: Method, run_dir: Path, cfg: Config,
                        frames: int | None) -> dict:
    return localize_job(Path(built["path"]), data, seq, method, run_dir, cfg, frames)


def _row(m: dict | None) -> dict:
    if m is None:
        return {}
    return {"first_reloc": m.get("first_reloc"), "n_reloc": m.get("n_reloc"), "mae": m.get("mae_online"),
            "mae_final": m.get("mae_final"),
            "mae_after_first_reloc": m.get("mae_online_after_first_reloc"), "frames": m.get("frames"),
            "n_overlap": m.get("n_overlap"),
            "fps": m.get("fps"), **_axis_row(m), **_integrity_row(m)}


#: Table I row key -> metrics.json key: the online errors in x/y and in z apart (eval.metrics); "mae"
#: and "mae_after_first_reloc" stay the 3D errors. None in a table made before they were measured.
AXIS_KEYS = {"mae_xy": "mae_online_xy", "mae_z": "mae_online_z", "z_error_max": "z_error_max_online",
             "mae_xy_after_first_reloc": "mae_online_xy_after_first_reloc",
             "mae_z_after_first_reloc": "mae_online_z_after_first_reloc",
             "z_error_max_after_first_reloc": "z_error_max_online_after_first_reloc"}


def _axis_row(m: dict) -> dict:
    return {k: m.get(key) for k, key in AXIS_KEYS.items()}


def _integrity_row(m: dict) -> dict:
    """What the aliasing-safe initial pose and the integrity monitor did (docs/backend.md)."""
    integ = m.get("integrity") or {}
    # accepted_error_max_m / accepted_over_1m: 3D errors (a wrong z counts); the xy / z maxima say where
    keys = ("first_overlap", "accepted_error_max_m", "accepted_over_1m", "accepted_error_xy_max_m",
            "accepted_error_z_max_m", "frames_without_pose", "frames_not_localized", "frames_lost")
    return {**{k: m.get(k) for k in keys},
            "integrity_lost": integ.get("integrity_lost"), "reinitialised": integ.get("reinitialised"),
            "ambiguous": integ.get("ambiguous")}


def build_table(pairs: list[tuple[str, str]], methods: list[str], results: dict) -> dict:
    """Rows (one per GT-Map and sequence, each method's 1st_r, #_r, MAE, and the improvements) plus a
    mean row per map: mean MAE per method, and the mean of the per-sequence improvements."""
    rows: list[dict[str, Any]] = []
    for map_seq, seq in pairs:
        r: dict[str, Any] = {"map": map_seq, "sequence": seq}
        for k in methods:
            r[k] = _row(results.get((map_seq, seq, k)))
        rows.append(r)
    return {"rows": rows, "means": summarise(rows, methods), "method_keys": methods,
            "methods": {k: METHODS[k].label for k in methods}}


def summarise(rows: list[dict[str, Any]], methods: list[str]) -> list[dict[str, Any]]:
    """Set each row's improvements of Filtered over Full and over LeGO-LOAM (in place) and return the
    mean row per map (maps in the rows' order): mean MAE and mean z MAE (``mae_z``, None without
    any) per method, and the mean of the per-sequence improvements. :func:`build_table` and
    ``tools/results_replace_method.py`` (one method's rows replaced) both tabulate through it."""
    for r in rows:
        filt = r.get("filtered", {}).get("mae")
        r["improvement_vs_full_pct"] = improvement(r.get("full", {}).get("mae"), filt)
        r["improvement_vs_odometry_pct"] = improvement(r.get("odometry", {}).get("mae"), filt)
    means = []
    for map_seq in dict.fromkeys(r["map"] for r in rows):
        mine = [r for r in rows if r["map"] == map_seq]
        mean: dict[str, Any] = {"map": map_seq, "sequences": [r["sequence"] for r in mine]}
        for k in methods:
            mean[k] = {key: _mean_of([r[k].get(key) for r in mine]) for key in ("mae", "mae_z")}
        for key in ("improvement_vs_full_pct", "improvement_vs_odometry_pct"):
            v = [r[key] for r in mine if r[key] is not None]
            mean[key] = float(np.mean(v)) if v else None
        means.append(mean)
    return means


def _mean_of(values: list) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


def _fmt(v, spec: str = ".3f") -> str:
    return "–" if v is None else format(v, spec)


def _pct(v) -> str:
    return "–" if v is None else f"{v:.2f} %"


def markdown(table: dict) -> str:
    """table1.md: what was run, the table (:func:`slam_movable.eval.report.table_markdown`, the one
    renderer of Table I, also used by docs/RESULTS.md), and what was not run."""
    from slam_movable.eval.report import table_markdown

    lines = ["# Table I (regenerated): re-localization in dynamic environments", "",
             f"Command: `{table.get('command', '')}`", "", f"Date: {table.get('date_utc', '')}", "",
             f"Data: `{table.get('data', '')}`; frames per localized sequence: "
             f"{table.get('frames') or 'all'}; map frames: {table.get('map_frames') or 'all'}. "
             "MAE = online mean absolute position error (m) vs DGPS, no alignment; 1st_r = frame index "
             "of the initial pose; #_r = frames with an accepted map match; MAE after 1st_r = from the "
             "initial pose on; z MAE = mean |z| error (m) of the same frames as MAE (x/y and z apart in "
             "table1.json / .csv); improvement = 100 (MAE_ref - MAE_filtered) / MAE_ref.", "",
             *table_markdown(table)]
    not_run = [m for m in table.get("missing", []) if len(m) == 3]
    failed = [m for m in table.get("missing", []) if len(m) > 3]
    if not_run:
        lines += ["", "Not run (yet): " + ", ".join(f"map {m} seq {s} {k}" for m, s, k in not_run)]
    if failed:
        lines += ["", "Failed (re-run the command to retry): " + "; ".join(
            f"map {m} seq {s} {k}: {err}" for m, s, k, err in failed)]
    lines += ["", "Mean rows: mean MAE over the map's sequences; improvements = mean of the per-sequence "
              "improvements. The oracle rows use the ground-truth labels as the filter: an upper bound "
              "for the learned filter, not a method of the paper.", ""]
    return "\n".join(lines)


def write_table(out: Path, table: dict) -> None:
    (out / "table1.md").write_text(markdown(table))
    write_json(out / "table1.json", table)
    methods = table["method_keys"]
    fields = ["map", "sequence"]
    for k in methods:
        fields += [f"{k}_first_reloc", f"{k}_n_reloc", f"{k}_mae", f"{k}_mae_final",
                   f"{k}_mae_after_first_reloc", f"{k}_frames", *(f"{k}_{a}" for a in AXIS_KEYS)]
    fields += ["improvement_vs_full_pct", "improvement_vs_odometry_pct"]
    with (out / "table1.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in table["rows"]:
            flat = {"map": r["map"], "sequence": r["sequence"],
                    "improvement_vs_full_pct": r["improvement_vs_full_pct"],
                    "improvement_vs_odometry_pct": r["improvement_vs_odometry_pct"]}
            for k in methods:
                c = r.get(k, {})
                flat.update({f"{k}_first_reloc": c.get("first_reloc"), f"{k}_n_reloc": c.get("n_reloc"),
                             f"{k}_mae": c.get("mae"), f"{k}_mae_final": c.get("mae_final"),
                             f"{k}_mae_after_first_reloc": c.get("mae_after_first_reloc"),
                             f"{k}_frames": c.get("frames"),
                             **{f"{k}_{a}": c.get(a) for a in AXIS_KEYS}})
            w.writerow(flat)
    plot_table(out / "table1_mae.png", table)


def plot_table(path: Path, table: dict) -> None:
    """Grouped bars: online MAE (m) per (GT-Map, sequence), one bar per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, methods = table["rows"], table["method_keys"]
    x = np.arange(len(rows))
    w = 0.8 / max(len(methods), 1)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(rows) + 2), 4), dpi=110)
    for i, k in enumerate(methods):
        v = [r.get(k, {}).get("mae") for r in rows]
        ax.bar(x + (i - (len(methods) - 1) / 2) * w, [np.nan if a is None else a for a in v], w,
               label=METHODS[k].label, hatch="//" if k == "oracle" else None)
    ax.set_xticks(x, [f"map {r['map']}\nseq {r['sequence']}" for r in rows], fontsize=8)
    ax.set_ylabel("MAE online [m]")
    ax.set_title("Table I: re-localization MAE per sequence and method")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# ======================================================================================== map extension
EXTENSION_METHODS = {"none": "Reloc. Full (unfiltered)", "learned": "Ours (Reloc. Filtered)",
                     "oracle": "Oracle filter (upper bound)"}


def extension_job(data: Path, sequences: list[str], store: Path, cfg: Config, filter_mode: str,
                  frames: int | None, run_out: Path) -> dict:
    """One filter of the map extension as an executor task: a fresh map file, the run folder, and the
    summary (also written to ``run_out/extension.json``, which marks the filter done for a resume)."""
    from slam_movable.eval.extension import extend_map

    for p in (store, Path(f"{store}-journal")):
        p.unlink(missing_ok=True)
    res = extend_map(Path(data), sequences, store, cfg, filter_mode, frames=frames, out=run_out,
                     progress=False)
    run_out.mkdir(parents=True, exist_ok=True)
    summary = {"fitness": res.fitness, "sessions": [vars(s) for s in res.sessions],
               "store": str(res.store_path)}
    write_json(run_out / "extension.json", summary)
    return clean(summary)


class MapExtensionRun:
    """One map extension to run or resume in ``out`` (a filter whose ``extension.json`` exists is taken
    as it is; ``report_only``: nothing runs, the finished filters are tabulated): its executor tasks
    (one per filter), :meth:`done`, and the table (:meth:`tabulate`, writes map_extension.md/.json).
    :func:`map_extension` runs one; eval.worlds runs several worlds' tasks on one executor. Arguments
    as :func:`map_extension`; ``name``: the world, in messages."""

    def __init__(self, data: Path, out: Path, cfg: Config, sequences: list[str], frames: int | None = None,
                 filters: list[str] | None = None, command: str = "", executor: Executor | None = None,
                 name: str = "", report_only: bool = False):
        out.mkdir(parents=True, exist_ok=True)
        self.out, self.sequences, self.frames, self.command, self.name = out, sequences, frames, command, name
        self.filters = filters or list(EXTENSION_METHODS)
        self.executor = executor or SerialExecutor()
        self.t_start = time.perf_counter()
        self.results: dict[str, dict] = {}
        self.errors: dict[str, str] = {}
        self.tasks: list[Task] = []
        for f in self.filters:
            summary = out / f / "extension.json"
            if summary.exists():
                self.results[f] = json.loads(summary.read_text())
            elif not report_only:  # report_only: a filter that has not finished is left out
                args = (Path(data), sequences, out / f"extended_{f}.db", cfg, f, frames, out / f)
                self.tasks.append(Task(f, extension_job, args, cfg.execution.cpus_per_task.extend_map))

    def done(self, task: Task, o: Outcome, bar: Any) -> None:
        bar.update(1)
        keep_traceback(self.out, task, o)
        if o.ok:
            self.results[task.key] = o.value
        else:
            self.errors[task.key] = str(o.error)
            who = f"{self.name}: " if self.name else ""
            bar.write(f"{who}map extension, filter {task.key}: FAILED: {o.error}")

    def tabulate(self) -> dict:
        """map_extension.json (returned) and map_extension.md under ``out``."""
        results, command, sequences, frames = self.results, self.command, self.sequences, self.frames
        missing = [[k, e] for k, e in self.errors.items()]
        filters_done = [f for f in self.filters if f in results]
        full, filt = results.get("none", {}).get("fitness"), results.get("learned", {}).get("fitness")
        table = {"command": command,
                 "date_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
                 "sequences": sequences, "frames": frames, "results": results,
                 "improvement_pct": improvement(full, filt), "missing": missing,
                 "execution": execution_info(self.executor, time.perf_counter() - self.t_start)}
        lines = ["# Multi-day map extension (regenerated)", "", f"Command: `{command}`", "",
                 f"Date: {table['date_utc']}", "", f"Sequences {', '.join(sequences)}; frames per sequence: "
                 f"{frames or 'all'}. Fitness = mean squared distance (m^2) of the composed trajectories to "
                 "the ground truth after ICP alignment (paper: 0.26 unfiltered, 0.13 filtered).", "",
                 "| method | fitness (m^2) | keyframe MAE per session (m) |", "|---|---|---|"]
        for f in filters_done:
            per = ", ".join(f"{s['sequence']}: {_fmt(s.get('mae'))}" for s in results[f]["sessions"])
            lines.append(f"| {EXTENSION_METHODS[f]} | {_fmt(results[f]['fitness'], '.4f')} | {per} |")
        lines += ["", f"Improvement filtered vs unfiltered: {_pct(table['improvement_pct'])}", ""]
        if missing:
            lines += ["Failed (re-run the command to retry): " + "; ".join(f"{k}: {e}" for k, e in missing),
                      ""]
        (self.out / "map_extension.md").write_text("\n".join(lines))
        write_json(self.out / "map_extension.json", table)
        return table


def map_extension(data: Path, out: Path, cfg: Config, sequences: list[str], frames: int | None = None,
                  filters: list[str] | None = None, command: str = "", progress: bool = True,
                  executor: Executor | None = None, report_only: bool = False) -> dict:
    """The paper's multi-day map extension (Sec. IV-C) for each filter: ``extend_map`` over
    ``sequences``, one map file per filter under ``out``, one task per filter on ``executor`` (default
    serial); writes ``map_extension.{md,json}``. A filter that fails is listed in ``missing`` with its
    error, the others finish. ``report_only``: run nothing, tabulate the filters that finished."""
    job = MapExtensionRun(data, out, cfg, sequences, frames, filters, command, executor,
                          report_only=report_only)
    bar = tqdm(total=len(job.tasks), desc="map-extension", unit=" filter", disable=not progress)
    job.executor.run(job.tasks, lambda task, o: job.done(task, o, bar))
    bar.close()
    return job.tabulate()
