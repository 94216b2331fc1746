"""``configs/execution.yaml``: how independent runs are executed (serial or Ray), and which stages of
one run get a process of their own."""

from __future__ import annotations

from typing import Literal

from slam_movable.config import Strict


class TaskCpus(Strict):
    localize: float  # Ray CPUs of one localization run
    build_map: float  # of one map build
    extend_map: float  # of one multi-day extension


class ProcessParams(Strict):
    """Stages of one localization loop in child processes (:mod:`slam_movable.child`)."""

    filter: Literal["auto", "on", "off"]  # the learned movable filter
    matching: Literal["auto", "on", "off"]  # the map registrations
    #: auto: runs of at least this many frames, without a viewer
    min_frames: int


class ExecutionConfig(Strict):
    cpus_per_task: TaskCpus
    #: a task whose worker process died is run again this many times, then reported failed
    max_retries: int
    object_store_mb: int  # local Ray's object store (MB)
    processes: ProcessParams
