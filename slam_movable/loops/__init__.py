"""The loops of the paper, stage by stage: building a map (Sec. III-B "Ground Truth Map Building",
:mod:`.mapping`), localizing in it (initial pose + continuous re-localization, :mod:`.localization`)
and adding one more day to a map (Sec. IV-C, :mod:`.extension`); the per-frame stages they share
(:mod:`.frontend`), the filter's read-ahead (:mod:`.prefetch`) and the child processes
(:mod:`.processes`). :mod:`.api` is the public streaming interface over them.

Frames: ``T_odo`` is the odometry's accumulated pose (its own frame, first scan = identity); every
other pose is T_world_sensor in the map's ENU world frame (metres). Per-stage times are milliseconds.
"""
