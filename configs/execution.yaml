# Execution of independent runs (slam_movable/eval/executor.py, docs/experiments.md "Parallel runs"):
# `experiment table1`, `experiment map-extension` and a batch `build-map` with --workers N (a local Ray
# with N CPUs) or --ray-address ADDR (a Ray cluster). --workers 1 runs in-process, without Ray.
cpus_per_task:          # Ray CPUs one task asks for: a task starts when that many are free
  localize: 1.0         # one localization run (its filter thread overlaps the loop; torch/ICP use 1 thread)
  build_map: 1.0        # one map build
  extend_map: 1.0       # one multi-day extension (its days run one after the other)
max_retries: 1          # a task whose worker died (killed, out of memory) runs again this often, then it is reported failed
object_store_mb: 256    # local Ray only: its shared-memory object store (tasks return small dicts)
# Stages of ONE localization run (localize, extend-map, experiments) in child processes of their own
# (ours, issue 11; docs/frontend.md "Processes"). The loop's C++ libraries hold Python's GIL (small_gicp)
# or give it back only between calls, so threads take turns rather than run side by side: the filter
# thread ran at half speed beside the main thread. The results are the same bit for bit either way
# (tests/test_loop_processes.py). auto: on for runs of at least min_frames frames (a child takes 1-3 s
# to start) without a viewer (it shows this process's submap and removed points).
processes:
  # the learned movable filter (needs segmentation.prefetch_frames > 0). off: on 2 cores the child's
  # copies of each scan and its own start cost more than it frees (ratio to KISS-ICP 0.83 with it, 0.92
  # without, docs/frontend.md "Processes"); worth trying with more cores
  filter: "off"
  matching: auto                # the map registrations: frame k's ICP beside frame k+1's odometry
  min_frames: 50
