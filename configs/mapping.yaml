# Map building and the map store (slam_movable/mapping/config.py:MappingConfig).
# The paper's "drop ground features" is cfg.paper.mapping.drop_ground_features, not here.
pose_source: auto
store_static: true
static_voxel_m: 0.3
feature_voxel_m: 0.2
# The keyframe rule of every loop (build-map on odometry or DGPS, extend-map; odometry/keyframes.py):
# a keyframe once the sensor moved this far or turned this much since the last one
keyframe_distance_m: 1.0        # LIO-SAM surroundingkeyframeAddingDistThreshold = 1.0 m (LeGO-LOAM: 0.3 m)
keyframe_angle_rad: 0.2         # LIO-SAM surroundingkeyframeAddingAngleThreshold = 0.2 rad
zlib_level: 1
