"""LeGO-LOAM front-end for the HDL-64E: range image, ground, segmentation, edge / planar features.

``FeatureExtractor(cfg)(frame) -> FeatureSet``; settings in ``configs/features.yaml``.
"""

from slam_movable.features.extractor import FeatureExtractor

__all__ = ["FeatureExtractor"]
