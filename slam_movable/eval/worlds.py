"""Table I and the map extension over several worlds (issue 32: results stated over worlds, not one).

A *world* is one simulated parking lot: the benchmark of one simulator seed, or any benchmark folder.

* ``--seeds 11,12,13``: world ``seed<S>`` is simulated once into ``DIR/worlds/seed<S>``
  (:func:`ensure_worlds`; simulated whole unless both ``--frames`` and ``--map-frames`` cap the frames
  used, then up to the larger of the two; a complete world is reused: the simulator's folder appears
  only when complete (:func:`slam_movable.outputs.atomic_folder`), its ``manifest.json`` says the seed,
  the simulator settings and the frames of each sequence, all checked against this run).
* several benchmark folders (``experiment table1 B1 B2 B3``): world ``<folder name>``, its seed read
  from its ``manifest.json`` where it has one.

Each world's Table I is made exactly as ``experiment table1 DATA --out DIR/<world>`` makes it
(:class:`slam_movable.eval.experiments.Table1Run`: maps cached, runs resumed), the tasks of every
world on one executor, so that Ray keeps all its CPUs busy across worlds. Then the summary over
worlds, ``DIR/summary.json`` and ``DIR/summary.md`` (:func:`summarise_worlds`): per (GT-Map,
sequence) pair and method the mean, min and max over worlds of MAE, MAE after 1st_r and z MAE, and the
issue's targets counted over every run of every world (thresholds: eval.report's ``TARGET_*``).
:func:`map_extension_worlds` does the same for the map extension (``DIR/<world>/map_extension.json``,
summary of fitness per world against its targets).
"""

from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from slam_movable.config import Config
from slam_movable.errors import ArgumentError, ConfigError, DataError
from slam_movable.eval.executor import Executor, Outcome, SerialExecutor, Task
from slam_movable.eval.report import (
    TARGET_ACCEPTED_ERROR_M,
    TARGET_BEATS_FULL_PER_WORLD,
    TARGET_EXTENSION_FITNESS,
    TARGET_EXTENSION_IMPROVEMENT_PCT,
    TARGET_EXTENSION_SESSION_MAE_M,
    TARGET_MAE_AFTER_M,
)
from slam_movable.jsonio import write_json

#: Table I row keys summarised over worlds (3D MAE, 3D MAE from the initial pose on, mean |z| error)
SUMMARY_KEYS = {"mae": "MAE", "mae_after_first_reloc": "MAE after 1st_r", "mae_z": "z MAE"}


@dataclass(frozen=True)
class World:
    """One world: ``name`` (``seed<S>`` or the folder's name: its tables go to ``DIR/<name>/``),
    ``data`` (the benchmark folder), ``seed`` (None: not known), ``simulated`` (True: ``data`` is
    ``DIR/worlds/seed<S>``, simulated here when missing)."""

    name: str
    data: Path
    seed: int | None
    simulated: bool = False


def parse_seeds(text: str) -> list[int]:
    """"11,12,13" -> [11, 12, 13]; anything but distinct integers is an ArgumentError."""
    items = [t.strip() for t in text.split(",") if t.strip()]
    try:
        seeds = [int(t) for t in items]
    except ValueError:
        raise ArgumentError(f"--seeds {text}: give whole numbers separated by commas, e.g. 11,12,13"
                            ) from None
    if not seeds:
        raise ArgumentError("--seeds: name at least one seed, e.g. 11,12,13")
    twice = sorted({s for s in seeds if seeds.count(s) > 1})
    if twice:
        raise ArgumentError(f"--seeds {text}: {twice[0]} is given twice; give each once")
    return seeds


def _manifest_seed(data: Path) -> int | None:
    try:
        seed = json.loads((data / "manifest.json").read_text()).get("seed")
    except (OSError, json.JSONDecodeError, AttributeError):
        return None
    return int(seed) if isinstance(seed, int) else None


def worlds_of(out: Path, data: list[Path] | None, seeds: str | None) -> list[World] | None:
    """The worlds of a command: ``--seeds`` (worlds ``seed<S>`` in ``out/worlds``) or several DATA
    folders (worlds named by their folders); None for one DATA folder and no seeds (one table, in
    ``out`` itself, as before). Neither or both: an ArgumentError."""
    data = list(data or [])
    if seeds is not None and data:
        raise ArgumentError("give DATA (one benchmark folder, or several) or --seeds, not both")
    if seeds is None and not data:
        raise ArgumentError("give DATA (a benchmark folder, or several: one world each) or --seeds S1,S2,S3 "
                            "(worlds simulated into OUT/worlds)")
    if seeds is not None:
        return [World(f"seed{s}", out / "worlds" / f"seed{s}", s, True) for s in parse_seeds(seeds)]
    if len(data) == 1:
        return None
    names = [Path(d).name for d in data]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ArgumentError(f"two DATA folders are named '{twice[0]}': each world is named by its folder "
                            "(its tables go to OUT/<name>); give folders of distinct names")
    return [World(n, Path(d), _manifest_seed(Path(d))) for n, d in zip(names, data, strict=True)]


# ======================================================================================== simulation
def sim_frames(frames: int | None, map_frames: int | None) -> int | None:
    """Frames per sequence to simulate: all (None) unless both the localized and the map frames are
    capped. (The simulated DGPS depends on the cap, so a world is only reused at the same cap.)"""
    return None if frames is None or map_frames is None else max(frames, map_frames)


def missing_sequences(world: World, cfg: Config, sequences: list[str], cap: int | None) -> list[str]:
    """The ``sequences`` that the simulated ``world`` lacks ([]: ready to use). A ConfigError when
    its folder holds something else: not a simulated world, another seed, other simulator or sensor
    settings, or another frame cap (the runs and maps made from it would not be this run's)."""
    path = world.data
    if not path.exists():
        return list(sequences)
    try:
        man = json.loads((path / "manifest.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{path}: not a simulated world (no readable manifest.json: {exc}); remove it or "
                          "use another --out") from None
    settings = json.loads(json.dumps({"sim": cfg.sim.model_dump(mode="json"),
                                      "sensor": cfg.sensor.model_dump(mode="json")}))
    if man.get("seed") != world.seed or man.get("config") != settings:
        raise ConfigError(f"{path}: simulated with seed {man.get('seed')} and other simulator settings than "
                          f"this run's (seed {world.seed}, --config); remove it or use another --out")
    cap = cap if cap is not None else cfg.sim.frames
    have = {s["name"]: s for s in man.get("sequences", [])}
    for name, s in have.items():
        want = s["planned_frames"] if cap is None else min(s["planned_frames"], cap)
        if s["frames"] != want:
            raise ConfigError(f"{path}: sequence {name} was simulated with {s['frames']} frames, this run "
                              f"needs {want} (--frames and --map-frames set the cap; the simulated DGPS "
                              "depends on it): use another --out, or the same caps as before")
    return [s for s in sequences if s not in have or not (path / "sequences" / s).is_dir()]


def simulate_world(path: Path, seed: int, sequences: list[str], frames: int | None, cfg: Config) -> str:
    """Simulate ``sequences`` of the world of ``seed`` into ``path`` (complete or not there at all:
    written under a temporary name, then renamed; replaces a world with fewer sequences)."""
    from slam_movable.outputs import atomic_folder
    from slam_movable.sim import simulate

    with atomic_folder(path) as tmp:
        simulate(tmp, cfg=cfg, seed=seed, sequences=sequences, frames=frames, progress=False)
    return str(path)


def ensure_worlds(worlds: list[World], cfg: Config, sequences: list[str], frames: int | None,
                  executor: Executor | None = None, progress: bool = True) -> dict[str, str]:
    """Simulate the ``sequences`` (capped at ``frames`` per sequence) of every simulated world that
    lacks them, one task per world on ``executor``; complete worlds are reused. Returns world name ->
    error for the worlds whose simulation failed."""
    tasks = []
    for w in worlds:
        if not w.simulated or w.seed is None:
            continue
        lack = missing_sequences(w, cfg, sequences, frames)
        if lack:
            have = json.loads((w.data / "manifest.json").read_text())["sequences"] if w.data.exists() else []
            every = sorted(set(sequences) | {s["name"] for s in have})
            tasks.append(Task(w.name, simulate_world, (w.data, w.seed, every, frames, cfg), 1.0))
    bar = tqdm(total=len(tasks), desc="simulate worlds", unit=" world", disable=not progress or not tasks)

    def done(task: Task, o: Outcome) -> None:
        bar.update(1)
        bar.write(f"{task.key}: {'simulated' if o.ok else f'simulation FAILED: {o.error}'}")

    outcomes = (executor or SerialExecutor()).run(tasks, done)
    bar.close()
    return {k: str(o.error) for k, o in outcomes.items() if not o.ok}


# ======================================================================================== Table I
def table1_worlds(worlds: list[World], out: Path, cfg: Config, maps: list[str] | None = None,
                  sequences: list[str] | None = None, methods: list[str] | None = None,
                  frames: int | None = None, map_frames: int | None = None, command: str = "",
                  progress: bool = True, report_only: bool = False,
                  executor: Executor | None = None) -> dict:
    """Table I on every world (each into ``out/<world>/``, as ``experiment table1 DATA --out
    out/<world>``), then ``out/summary.{json,md}`` (:func:`summarise_worlds`). Arguments as
    :func:`slam_movable.eval.experiments.table1`; ``report_only`` also simulates nothing. A world that
    cannot be simulated or read is listed in the summary with its error, the others go on. Returns
    the summary."""
    from slam_movable.eval.experiments import Table1Run, check_table1_args, table1_pairs

    maps, methods = check_table1_args(cfg, maps, methods)
    executor = executor or SerialExecutor()
    needed = sorted({x for pair in table1_pairs(cfg, maps, sequences) for x in pair})
    errors = {} if report_only else ensure_worlds(worlds, cfg, needed, sim_frames(frames, map_frames),
                                                  executor, progress)
    jobs: dict[str, Table1Run] = {}
    for w in worlds:
        if w.name in errors:
            continue
        try:
            jobs[w.name] = Table1Run(w.data, out / w.name, cfg, maps, sequences, methods, frames, map_frames,
                                     command, report_only, executor, name=w.name)
        except DataError as exc:
            errors[w.name] = f"{type(exc).__name__}: {exc}"
    _run_jobs(jobs, executor, "table1 over worlds", " run", progress)
    tables = {name: job.tabulate() for name, job in jobs.items()}
    summary = summarise_worlds(tables, worlds, errors)
    summary.update(command=command, date_utc=_now(), frames=frames, map_frames=map_frames)
    return _write_summary(out, summary, summary_markdown)


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")


def _run_jobs(jobs: dict[str, Any], executor: Executor, desc: str, unit: str, progress: bool) -> None:
    """The tasks of every world's job on one executor (keys prefixed by the world), each outcome handed
    to its job's ``done`` under the task's own key."""
    own: dict[str, tuple[Any, Task]] = {}
    tasks: list[Task] = []
    for name, job in jobs.items():
        for t in job.tasks:
            key = f"{name} {t.key}"
            own[key] = (job, t)
            tasks.append(Task(key, t.fn, t.args, t.cpus, tuple(f"{name} {a}" for a in t.after)))
    total = sum(getattr(job, "n_runs", len(job.tasks)) for job in jobs.values())
    bar = tqdm(total=total, desc=desc, unit=unit, disable=not progress, dynamic_ncols=True)

    def done(task: Task, o: Outcome) -> None:
        job, t = own[task.key]
        job.done(t, Outcome(t.key, o.value, o.error, o.seconds, o.traceback), bar)

    executor.run(tasks, done)
    bar.close()


def stats(values: dict[str, float | None]) -> dict:
    """``mean``, ``min``, ``max``, ``n`` over the worlds that have a value (None where none has), and
    ``values`` (world -> value)."""
    v = {k: float(x) for k, x in values.items() if x is not None}
    a = np.array(list(v.values()))
    if not len(a):
        return {"mean": None, "min": None, "max": None, "n": 0, "values": {}}
    return {"mean": float(a.mean()), "min": float(a.min()), "max": float(a.max()), "n": len(a), "values": v}


def summarise_worlds(tables: dict[str, dict], worlds: list[World], errors: dict[str, str] | None = None
                     ) -> dict:
    """The summary over worlds of the Table I dicts ``tables`` (world name -> table1.json): per pair
    and method :func:`stats` of :data:`SUMMARY_KEYS` over worlds, and the targets (:func:`targets`).
    ``errors``: worlds without a table (name -> why)."""
    errors = errors or {}
    methods = list(dict.fromkeys(k for t in tables.values() for k in t["method_keys"]))
    labels = {k: v for t in tables.values() for k, v in t.get("methods", {}).items()}
    pairs = list(dict.fromkeys((r["map"], r["sequence"]) for t in tables.values() for r in t["rows"]))
    rows = {name: {(r["map"], r["sequence"]): r for r in t["rows"]} for name, t in tables.items()}
    out_pairs = []
    for pair in pairs:
        p: dict[str, Any] = {"map": pair[0], "sequence": pair[1],
                             "worlds": [n for n in tables if pair in rows[n]]}
        for k in methods:
            cells = {n: (rows[n].get(pair) or {}).get(k) or {} for n in tables}
            p[k] = {key: stats({n: c.get(key) for n, c in cells.items()}) for key in SUMMARY_KEYS}
        out_pairs.append(p)
    info = [{"name": w.name, "seed": w.seed, "data": str(w.data),
             "table": f"{w.name}/table1.json" if w.name in tables else None,
             "missing_runs": len(tables[w.name].get("missing", [])) if w.name in tables else None,
             "failed_runs": sum(1 for m in tables[w.name].get("missing", []) if len(m) > 3)
             if w.name in tables else None,
             "error": errors.get(w.name)} for w in worlds]
    return {"worlds": info, "method_keys": methods, "methods": labels, "pairs": out_pairs,
            "targets": targets(tables, out_pairs)}


def _pair(r: dict) -> str:
    return f"{r['map']}/{r['sequence']}"


def targets(tables: dict[str, dict], pairs: list[dict]) -> dict:
    """The issue's targets over every run of every world: Filtered beats Full on >=
    TARGET_BEATS_FULL_PER_WORLD of the pairs of each world and on every pair's mean over worlds;
    Filtered MAE after the initial pose <= TARGET_MAE_AFTER_M on every pair of every world (a run
    without an initial pose misses it); no accepted pose more than TARGET_ACCEPTED_ERROR_M off (3D
    error) in any Filtered run (a run with no accepted pose is clean). Empty without Filtered runs."""
    if not any("filtered" in t["method_keys"] for t in tables.values()):
        return {}
    per_world = []
    after: dict[str, Any] = {"threshold_m": TARGET_MAE_AFTER_M, "runs": 0, "ok": 0, "missed": []}
    accepted: dict[str, Any] = {"threshold_m": TARGET_ACCEPTED_ERROR_M, "runs": 0, "clean": 0, "off": [],
                                "unknown": []}
    for name, t in tables.items():
        done = [r for r in t["rows"] if (r.get("filtered") or {}).get("mae") is not None
                and (r.get("full") or {}).get("mae") is not None]
        lost = [_pair(r) for r in done if not r["filtered"]["mae"] < r["full"]["mae"]]
        per_world.append({"world": name, "beats": len(done) - len(lost), "pairs": len(done), "lost_on": lost,
                          "met": bool(done) and (len(done) - len(lost)) / len(done)
                          >= TARGET_BEATS_FULL_PER_WORLD - 1e-9})
        for r in t["rows"]:
            c = r.get("filtered") or {}
            if c.get("mae") is None:
                continue
            after["runs"] += 1
            v = c.get("mae_after_first_reloc")
            if v is not None and v <= TARGET_MAE_AFTER_M:
                after["ok"] += 1
            else:
                after["missed"].append({"world": name, "pair": _pair(r), "value": v})
            accepted["runs"] += 1
            off = c.get("accepted_over_1m")
            if off is None and not c.get("n_reloc"):
                off = 0  # no accepted pose at all
            if off is None:
                accepted["unknown"].append({"world": name, "pair": _pair(r)})
            elif off > 0:
                accepted["off"].append({"world": name, "pair": _pair(r), "frames": off,
                                        "max_m": c.get("accepted_error_max_m")})
            else:
                accepted["clean"] += 1
    both = [p for p in pairs if (p.get("filtered") or {}).get("mae", {}).get("mean") is not None
            and (p.get("full") or {}).get("mae", {}).get("mean") is not None]
    mean_lost = [_pair(p) for p in both if not p["filtered"]["mae"]["mean"] < p["full"]["mae"]["mean"]]
    after["met"] = after["runs"] > 0 and after["ok"] == after["runs"]
    accepted["met"] = accepted["runs"] > 0 and accepted["clean"] == accepted["runs"]
    return {"beats_full_per_world": {"share": TARGET_BEATS_FULL_PER_WORLD, "worlds": per_world,
                                     "met": bool(per_world) and all(w["met"] for w in per_world)},
            "beats_full_on_mean": {"beats": len(both) - len(mean_lost), "pairs": len(both),
                                   "lost_on": mean_lost, "met": bool(both) and not mean_lost},
            "mae_after_first_reloc": after, "accepted_over_1m": accepted}


def _f(v: float | None, spec: str = ".3f") -> str:
    return "–" if v is None else format(v, spec)


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{v:.1f} %"


def _cell(s: dict) -> str:
    """mean [min, max] (one world: the value alone)."""
    if s.get("mean") is None:
        return "–"
    return _f(s["mean"]) if s["n"] == 1 else f"{_f(s['mean'])} [{_f(s['min'])}, {_f(s['max'])}]"


def _met(ok: bool) -> str:
    return "**met**" if ok else "**missed**"


def _world_line(w: dict) -> str:
    seed = f"seed {w['seed']}" if w["seed"] is not None else "seed unknown"
    where = f"`{w['table']}`" if w["table"] else f"no table: {w['error']}"
    return f"- **{w['name']}** ({seed}, data `{w['data']}`): {where}"


def _after_miss(m: dict) -> str:
    value = "no initial pose" if m["value"] is None else f"{m['value']:.3f} m"
    return f"{m['world']} {m['pair']} ({value})"


def _off(o: dict) -> str:
    return f"{o['world']} {o['pair']} ({o['frames']} frames, max {_f(o['max_m'], '.2f')} m)"


def target_lines(tg: dict) -> list[str]:
    """The targets of a summary, one line each (what ``summary.md`` says)."""
    if not tg:
        return ["- Targets: counted on the filtered method (and full), which this run has not."]
    pw, mean = tg["beats_full_per_world"], tg["beats_full_on_mean"]
    after, acc = tg["mae_after_first_reloc"], tg["accepted_over_1m"]
    worlds = "; ".join(f"{w['world']} {w['beats']}/{w['pairs']}"
                       + (f" (lost on {', '.join(w['lost_on'])})" if w["lost_on"] else "")
                       for w in pw["worlds"])
    n_met = sum(w["met"] for w in pw["worlds"])
    beats = (f"- Filtered beats Full on >= {pw['share'] * 11:.0f} / 11 of the pairs on every world: "
             f"**{n_met} / {len(pw['worlds'])}** worlds ({worlds}): {_met(pw['met'])}")
    on_mean = (f"- Filtered beats Full on the mean over worlds: **{mean['beats']} / {mean['pairs']}** pairs"
               + (f"; not on {', '.join(mean['lost_on'])}" if mean["lost_on"] else "")
               + f": {_met(mean['met'])}")
    close = (f"- Filtered MAE after the initial pose <= {after['threshold_m']:.2f} m (3D) on every pair of "
             f"every world: **{after['ok']} / {after['runs']}** runs"
             + ("; missed on " + ", ".join(map(_after_miss, after["missed"])) if after["missed"] else "")
             + f": {_met(after['met'])}")
    clean = (f"- No accepted pose more than {acc['threshold_m']:.0f} m off (3D error) in any Filtered run: "
             f"**{acc['clean']} / {acc['runs']}** runs clean"
             + ("; off in " + "; ".join(map(_off, acc["off"])) if acc["off"] else "")
             + (f"; not known in {len(acc['unknown'])}" if acc["unknown"] else "") + f": {_met(acc['met'])}")
    return [beats, on_mean, close, clean]


def summary_markdown(s: dict) -> str:
    """summary.md: the worlds (each seed named), the targets, and per pair the mean [min, max] over
    worlds of MAE, MAE after 1st_r and z MAE per method."""
    lines = ["# Table I over worlds", "", f"Command: `{s.get('command', '')}`", "",
             f"Date: {s.get('date_utc', '')}", "",
             f"Frames per localized sequence: {s.get('frames') or 'all'}; map frames: "
             f"{s.get('map_frames') or 'all'}. Each world's Table I is `<world>/table1.md`.", "",
             *summary_body(s, "##")]
    return "\n".join(lines) + "\n"


def summary_body(s: dict, level: str) -> list[str]:
    """The worlds, the targets and the per-pair table of a Table I summary, under headings of
    ``level`` ("##": summary.md; deeper inside docs/RESULTS.md)."""
    methods = s["method_keys"]
    head = ["GT-Map", "seq", "worlds"] + [f"{s['methods'].get(k, k)}: {c}" for k in methods
                                          for c in SUMMARY_KEYS.values()]
    lines = [f"{level} Worlds ({len(s['worlds'])})", "", *(_world_line(w) for w in s["worlds"]), "",
             f"{level} Targets, over every run of every world", "", *target_lines(s["targets"]), "",
             f"{level} Per pair: mean [min, max] over worlds", "",
             "MAE = online mean 3D position error (m) vs DGPS; MAE after 1st_r = from the initial pose on; "
             "z MAE = mean |z| error (m) of the frames of MAE. '–': no world has the figure.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for p in s["pairs"]:
        cells = [_cell(p[k][key]) for k in methods for key in SUMMARY_KEYS]
        lines.append(f"| {p['map']} | {p['sequence']} | {len(p['worlds'])} | " + " | ".join(cells) + " |")
    return lines


# ======================================================================================== map extension
def map_extension_worlds(worlds: list[World], out: Path, cfg: Config, sequences: list[str],
                         frames: int | None = None, filters: list[str] | None = None, command: str = "",
                         progress: bool = True, executor: Executor | None = None,
                         report_only: bool = False) -> dict:
    """The map extension on every world (each into ``out/<world>/``, as ``experiment map-extension
    DATA --out out/<world>``; simulated worlds made as for Table I, capped at ``frames``), then
    ``out/summary.{json,md}`` (:func:`summarise_extension_worlds`). Returns the summary.
    ``report_only``: nothing is simulated or run, the filters that finished are tabulated."""
    from slam_movable.eval.experiments import MapExtensionRun

    executor = executor or SerialExecutor()
    errors = {} if report_only else ensure_worlds(worlds, cfg, sorted(set(sequences)), frames, executor,
                                                  progress)
    jobs = {}
    for w in worlds:
        if w.name in errors:
            continue
        if not w.data.exists():
            errors[w.name] = f"DataError: {w.data}: no such data set"
            continue
        jobs[w.name] = MapExtensionRun(w.data, out / w.name, cfg, sequences, frames, filters, command,
                                       executor, name=w.name, report_only=report_only)
    _run_jobs(jobs, executor, "map-extension over worlds", " filter", progress)
    tables = {name: job.tabulate() for name, job in jobs.items()}
    summary = summarise_extension_worlds(tables, worlds, errors)
    summary.update(command=command, date_utc=_now(), sequences=sequences, frames=frames)
    return _write_summary(out, summary, extension_summary_markdown)


def summarise_extension_worlds(tables: dict[str, dict], worlds: list[World],
                               errors: dict[str, str] | None = None) -> dict:
    """Per world (map_extension.json dicts ``tables``): the fitness of each filter, the improvement of
    learned over none, the largest session keyframe MAE of the learned run, and whether it meets
    fitness <= TARGET_EXTENSION_FITNESS, improvement >= TARGET_EXTENSION_IMPROVEMENT_PCT and every
    session's keyframe MAE <= TARGET_EXTENSION_SESSION_MAE_M; and :func:`stats` of them over worlds."""
    errors = errors or {}
    per: list[dict[str, Any]] = []
    for w in worlds:
        t = tables.get(w.name)
        if t is None:
            per.append({"name": w.name, "seed": w.seed, "data": str(w.data), "error": errors.get(w.name)})
            continue
        res = t.get("results", {})
        fit = {f: r.get("fitness") for f, r in res.items()}
        maes = [s.get("mae") for s in (res.get("learned") or {}).get("sessions", [])]
        worst = max((m for m in maes if m is not None), default=None)
        imp, learned = t.get("improvement_pct"), fit.get("learned")
        checks = {"fitness": learned is not None and learned <= TARGET_EXTENSION_FITNESS,
                  "improvement": imp is not None and imp >= TARGET_EXTENSION_IMPROVEMENT_PCT,
                  "session_mae": bool(maes) and None not in maes and worst is not None
                  and worst <= TARGET_EXTENSION_SESSION_MAE_M}
        per.append({"name": w.name, "seed": w.seed, "data": str(w.data),
                    "table": f"{w.name}/map_extension.json", "failed_runs": len(t.get("missing", [])),
                    "fitness": fit, "improvement_pct": imp, "session_mae_max": worst,
                    "sessions_mae": {s["sequence"]: s.get("mae") for s in (res.get("learned") or {})
                                     .get("sessions", [])}, "targets": checks, "met": all(checks.values()),
                    "error": errors.get(w.name)})
    done = [w for w in per if "fitness" in w]
    filters = list(dict.fromkeys(f for w in done for f in w["fitness"]))
    over = {"fitness": {f: stats({w["name"]: w["fitness"].get(f) for w in done}) for f in filters},
            "improvement_pct": stats({w["name"]: w["improvement_pct"] for w in done}),
            "session_mae_max": stats({w["name"]: w["session_mae_max"] for w in done})}
    return {"worlds": per, "over_worlds": over,
            "targets": {"fitness_m2": TARGET_EXTENSION_FITNESS,
                        "improvement_pct": TARGET_EXTENSION_IMPROVEMENT_PCT,
                        "session_mae_m": TARGET_EXTENSION_SESSION_MAE_M,
                        "worlds_met": sum(1 for w in done if w["met"]), "worlds": len(done),
                        "met": bool(done) and all(w["met"] for w in done)}}


def extension_summary_markdown(s: dict) -> str:
    """summary.md of the map extension over worlds: one row per world, and the targets counted."""
    lines = ["# Multi-day map extension over worlds", "", f"Command: `{s.get('command', '')}`", "",
             f"Date: {s.get('date_utc', '')}", "", *extension_summary_body(s)]
    return "\n".join(lines) + "\n"


def extension_summary_body(s: dict) -> list[str]:
    """The targets and the per-world rows of a map-extension summary."""
    tg = s["targets"]
    lines = [f"Sequences {', '.join(s.get('sequences', []))}; frames per sequence: "
             f"{s.get('frames') or 'all'}. Targets per world: filtered fitness <= "
             f"{tg['fitness_m2']} m^2, >= {tg['improvement_pct']:.0f} % under unfiltered, every session's "
             f"keyframe MAE <= {tg['session_mae_m']:.2f} m.", "",
             f"Worlds meeting all three: **{tg['worlds_met']} / {tg['worlds']}**: {_met(tg['met'])}", "",
             "| world | seed | fitness filtered (m^2) | fitness unfiltered (m^2) | improvement "
             "| worst session MAE (m) | targets |", "|---|---|---|---|---|---|---|"]
    for w in s["worlds"]:
        seed = "–" if w["seed"] is None else str(w["seed"])
        if "fitness" not in w:
            lines.append(f"| {w['name']} | {seed} | no result: {w.get('error')} | | | | |")
            continue
        miss = [k for k, ok in w["targets"].items() if not ok]
        lines.append(f"| {w['name']} | {seed} | {_f(w['fitness'].get('learned'), '.4f')} | "
                     f"{_f(w['fitness'].get('none'), '.4f')} | {_pct(w['improvement_pct'])} | "
                     f"{_f(w['session_mae_max'])} | {'met' if not miss else 'missed: ' + ', '.join(miss)} |")
    return lines


def _write_summary(out: Path, summary: dict, markdown: Callable[[dict], str]) -> dict:
    """``out/summary.json`` and ``out/summary.md`` (rendered by ``markdown``); returns ``summary``."""
    write_json(out / "summary.json", summary)
    (out / "summary.md").write_text(markdown(summary))
    return summary
