"""Execution engines for independent runs: in-process and serial (``--workers 1``), or Ray (``--workers
N`` starts a local Ray with N CPUs; ``--ray-address ADDR`` joins a running cluster).

A :class:`Task` is a module-level function with its arguments, the CPUs it asks for, and the tasks it
must wait for (``after``): their results are passed first, before ``args`` (a map build's path to the
runs that localize in it). Tasks are given in an order where every task comes after the ones it waits
for; the serial engine runs them in that order. Both engines return one :class:`Outcome` per task, by
key: the callers tabulate results in their own fixed order, so a table is the same whichever engine or
completion order produced it. A task that raises, or whose worker dies, is an outcome with ``error``
set; the other tasks go on (a task waiting for a failed one fails with "waits for ... which failed").

Ray is an optional dependency (``pip install 'slam-movable[ray]'``), imported only by :class:`RayExecutor`.
"""

from __future__ import annotations

import logging
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from slam_movable.errors import ConfigError

if TYPE_CHECKING:
    from slam_movable.config import Config

log = logging.getLogger("slam_movable.eval.executor")

RAY_HINT = "pip install 'slam-movable[ray]' (or pip install ray)"


@dataclass(frozen=True)
class Task:
    """One independent piece of work: ``fn(*results of after, *args)``."""

    key: str
    fn: Callable[..., Any]
    args: tuple = ()
    cpus: float = 1.0
    after: tuple[str, ...] = ()


@dataclass
class Outcome:
    key: str
    value: Any = None
    error: str | None = None
    seconds: float = 0.0
    traceback: str | None = None  # the failed task's whole traceback, where the engine kept it

    @property
    def ok(self) -> bool:
        return self.error is None


def describe(exc: BaseException) -> str:
    """One line naming what went wrong: the task's own exception, unwrapped from Ray's, and where it was
    raised (the innermost frame of the project's code, ``at slam_movable/x.py:123 in fn``)."""
    cause = getattr(exc, "cause", None)  # ray.exceptions.RayTaskError keeps the task's exception
    if isinstance(cause, BaseException):
        exc = cause
    text = str(exc).strip().splitlines()
    line = f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")
    where = raised_at(exc)
    return f"{line} ({where})" if where else line


def raised_at(exc: BaseException) -> str | None:
    """``at slam_movable/x.py:123 in fn``: the innermost traceback frame in the project's own code
    (numpy's or gtsam's frames below it say less than the call that handed them bad data)."""
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if "slam_movable" in f.filename]
    if not frames:
        return None
    f = frames[-1]
    path = f.filename[f.filename.rfind("slam_movable"):]
    return f"at {path}:{f.lineno} in {f.name}"


def _timed(fn: Callable[..., Any], args: tuple, *deps: Any) -> tuple[Any, float]:
    t0 = time.perf_counter()
    return fn(*deps, *args), time.perf_counter() - t0


def _check_order(tasks: list[Task]) -> None:
    seen: set[str] = set()
    for t in tasks:
        if t.key in seen:
            raise ValueError(f"task key '{t.key}' given twice")
        missing = [d for d in t.after if d not in seen]
        if missing:
            raise ValueError(f"task '{t.key}' waits for {missing}, which do not come before it")
        seen.add(t.key)


def _dependency_failed(task: Task, outcomes: dict[str, Outcome]) -> Outcome | None:
    for d in task.after:
        o = outcomes.get(d)
        if o is not None and not o.ok:
            return Outcome(task.key, error=f"waits for {d}, which failed ({o.error})")
    return None


Callback = Callable[[Task, Outcome], None]


@dataclass
class SerialExecutor:
    """Every task in this process, one after the other, in the order given."""

    engine: str = field(default="serial", init=False)
    workers: int = field(default=1, init=False)
    address: str | None = field(default=None, init=False)

    def run(self, tasks: list[Task], on_done: Callback | None = None) -> dict[str, Outcome]:
        _check_order(tasks)
        out: dict[str, Outcome] = {}
        for t in tasks:
            o = _dependency_failed(t, out)
            if o is None:
                t0 = time.perf_counter()
                try:
                    value, secs = _timed(t.fn, t.args, *[out[d].value for d in t.after])
                    o = Outcome(t.key, value, None, secs)
                except Exception as exc:  # reported as the task's outcome; the others go on
                    log.warning("task %s failed", t.key, exc_info=True)  # the whole traceback, in the log
                    o = Outcome(t.key, error=describe(exc), seconds=time.perf_counter() - t0,
                                traceback="".join(traceback.format_exception(exc)))
            out[t.key] = o
            if on_done is not None:
                on_done(t, o)
        return out

    def close(self) -> None:
        pass

    def __enter__(self) -> SerialExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def import_ray():
    try:
        import ray
    except ImportError as exc:
        raise ConfigError(f"--workers > 1 and --ray-address run on Ray, which is not installed: "
                          f"{RAY_HINT}; or run serially with --workers 1") from exc
    return ray


class RayExecutor:
    """Each task one Ray task asking for ``task.cpus`` CPUs; dependencies are Ray object references,
    so a run starts once the map it needs is built. Uses the Ray already initialised in this process
    if there is one (and leaves it running), else starts a local one with ``workers`` CPUs, or joins
    the cluster at ``address``; shuts down only what it started."""

    engine = "ray"

    def __init__(self, workers: int | None, address: str | None, max_retries: int, object_store_mb: int):
        ray = import_ray()
        self.address = address
        self.max_retries = max_retries
        self._owned = False
        if not ray.is_initialized():
            kw: dict[str, Any] = {"include_dashboard": False, "configure_logging": False}
            try:
                if address:
                    ray.init(address=address, **kw)
                else:
                    # "local": a new Ray of our own, even where a cluster runs (or ran) on this node
                    ray.init(address="local", num_cpus=workers, object_store_memory=object_store_mb * 2 ** 20,
                             **kw)
            except Exception as exc:
                where = f"the Ray cluster at {address}" if address else f"a local Ray with {workers} CPUs"
                raise ConfigError(f"cannot start {where}: {describe(exc)}") from exc
            self._owned = True
        self.workers = int(ray.cluster_resources().get("CPU", workers or 0))
        self._ray = ray

    def run(self, tasks: list[Task], on_done: Callback | None = None) -> dict[str, Outcome]:
        _check_order(tasks)
        ray = self._ray
        remote = ray.remote(_timed)
        refs: dict[str, Any] = {}
        pending: dict[Any, Task] = {}
        seconds: dict[str, Any] = {}
        for t in tasks:  # two returns: the value (what waiting tasks get) and the time it took
            opts = remote.options(num_cpus=t.cpus, max_retries=self.max_retries, name=t.key, num_returns=2)
            ref, seconds[t.key] = opts.remote(t.fn, t.args, *[refs[d] for d in t.after])
            refs[t.key] = ref
            pending[ref] = t
        out: dict[str, Outcome] = {}
        started = time.perf_counter()
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                t = pending.pop(ref)
                try:
                    value, secs = ray.get([ref, seconds[t.key]])
                    o = Outcome(t.key, value, None, secs)
                except Exception as exc:  # the task raised, or its worker died: reported, others go on
                    o = _dependency_failed(t, out) or Outcome(
                        t.key, error=describe(exc), seconds=time.perf_counter() - started,
                        traceback=str(exc))  # RayTaskError's text holds the remote traceback
                out[t.key] = o
                if on_done is not None:
                    on_done(t, o)
        for t in tasks:  # a dependent may come back before the task it waited for: name the cause
            if not out[t.key].ok:
                dep = _dependency_failed(t, out)
                if dep is not None:
                    out[t.key] = dep
        return out

    def close(self) -> None:
        if self._owned and self._ray.is_initialized():
            self._ray.shutdown()
        self._owned = False

    def __enter__(self) -> RayExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


Executor = SerialExecutor | RayExecutor


def make_executor(workers: int, address: str | None, cfg: Config) -> Executor:
    """``workers == 1`` and no address: serial, in this process (Ray never imported); else Ray, with
    the retries and object store of ``cfg.execution``."""
    if workers < 1:
        raise ConfigError(f"--workers must be at least 1, not {workers}")
    if workers == 1 and not address:
        return SerialExecutor()
    ex = cfg.execution
    return RayExecutor(workers, address, max_retries=ex.max_retries, object_store_mb=ex.object_store_mb)


def execution_info(executor: Executor, wall_s: float) -> dict:
    """What table1.json / map_extension.json record of how the runs were executed."""
    return {"engine": executor.engine, "workers": executor.workers, "address": executor.address,
            "wall_s": round(wall_s, 2)}
