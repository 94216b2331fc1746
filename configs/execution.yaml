# Execution of independent runs (slam_movable/eval/executor.py, docs/experiments.md "Parallel runs"):
# `experiment table1`, `experiment map-extension` and a batch `build-map` with --workers N (a local Ray
# with N CPUs) or --ray-address ADDR (a Ray cluster). --workers 1 runs in-process, without Ray.
cpus_per_task:          # Ray CPUs one task asks for: a task starts when that many are free
  localize: 1.0         # one localization run (its filter thread overlaps the loop; torch/ICP use 1 thread)
  build_map: 1.0        # one map build
  extend_map: 1.0       # one multi-day extension (its days run one after the other)
max_retries: 1          # a task whose worker died (killed, out of memory) runs again this often, then it is reported failed
object_store_mb: 256    # local Ray only: its shared-memory object store (tasks return small dicts)
