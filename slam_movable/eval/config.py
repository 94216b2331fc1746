"""``configs/execution.yaml``: how independent runs are executed (serial or Ray)."""

from __future__ import annotations

from slam_movable.config import Strict


class TaskCpus(Strict):
    localize: float  # Ray CPUs of one localization run
    build_map: float  # of one map build
    extend_map: float  # of one multi-day extension


class ExecutionConfig(Strict):
    cpus_per_task: TaskCpus
    #: a task whose worker process died is run again this many times, then reported failed
    max_retries: int
    object_store_mb: int  # local Ray's object store (MB)
