"""Evaluation: localization metrics (MAE online/final, 1st_r, #_r, APE) and plots."""

from slam_movable.eval.metrics import ApeStats, ape, localization_metrics, position_errors

__all__ = ["ApeStats", "ape", "localization_metrics", "position_errors"]
