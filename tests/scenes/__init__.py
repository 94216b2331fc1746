"""Analytic ray-cast scenes for the tests (and the benchmark tools' no-data mode): ``toy`` casts
labelled scenes in the sensor frame for the segmentation stage, ``synthetic`` casts moving sweeps of a
world-frame lot for the front-end. Neither is the simulator (:mod:`slam_movable.sim`), and neither
ships with the package."""
