"""Ground-truth masks from labels and boxes; the class-weighted multi-resolution loss."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from slam_movable import labels as sk
from slam_movable.errors import DataError
from slam_movable.segmentation.loss import class_weight_from_counts, downsample_target, multires_loss
from slam_movable.segmentation.masks import ground_truth, mask_from_boxes, mask_from_labels
from slam_movable.types import Box3D, Frame


def test_mask_from_rotated_box():
    box = Box3D(center=[10.0, 0.0, -1.0], size=[4.0, 2.0, 1.5], yaw=np.pi / 2, label=sk.CAR)
    # Rotated by 90 deg: the box is 2 m long in x and 4 m in y.
    xyz = np.array([[10.0, 1.9, -1.0], [10.9, 0.0, -1.0], [11.2, 0.0, -1.0], [10.0, 0.0, 0.0], [10, 2.1, -1]])
    np.testing.assert_array_equal(mask_from_boxes(xyz, [box]), [True, True, False, False, False])
    wall = Box3D(center=[10.0, 0.0, -1.0], size=[4.0, 2.0, 1.5], yaw=0.0, label=sk.BUILDING)
    assert not mask_from_boxes(xyz, [wall]).any()  # a static class is never movable
    assert mask_from_boxes(xyz, [box], margin_m=0.3)[2]


def test_ground_truth_sources():
    pts = np.zeros((3, 4), np.float32)
    pts[:, 0] = [10.0, 20.0, 30.0]
    lab = sk.compose(np.array([sk.CAR, sk.ROAD, sk.MOVING_PERSON]), np.array([3, 0, 9]))
    np.testing.assert_array_equal(mask_from_labels(lab), [True, False, True])
    box = Box3D([20.0, 0, 0], [1, 1, 1], 0.0, sk.PERSON)
    f = Frame(4, 0.0, pts, labels=lab, boxes=[box], source="seq/000004.bin")
    np.testing.assert_array_equal(ground_truth(f), [True, False, True])
    np.testing.assert_array_equal(ground_truth(f, prefer="boxes"), [False, True, False])
    with pytest.raises(DataError, match=r"seq/000004.bin #4"):
        ground_truth(Frame(4, 0.0, pts, source="seq/000004.bin"))


def test_downsample_target_any_movable_and_ignore():
    t = torch.full((1, 4, 4), -1, dtype=torch.long)
    t[0, 0, 0] = 0
    t[0, 0, 1] = 1
    t[0, 3, 3] = 0
    d = downsample_target(t, (2, 2))
    assert d.tolist() == [[[1, -1], [-1, 0]]]


def test_class_weighting_of_the_loss():
    logits = torch.zeros(1, 2, 1, 4)  # p = 0.5 everywhere: CE = log 2 per pixel
    target = torch.tensor([[[0, 0, 0, 1]]])
    ce = np.log(2.0)
    assert float(multires_loss([logits], target, omega=1.0)) == pytest.approx(ce)
    # A confident, wrong prediction on the movable pixel costs omega times more.
    logits2 = torch.zeros(1, 2, 1, 4)
    logits2[0, 0, 0, 3] = 5.0
    l1 = float(multires_loss([logits2], target, omega=1.0))
    l10 = float(multires_loss([logits2], target, omega=10.0))
    w = torch.tensor([1.0, 10.0])
    assert l10 == pytest.approx(float(F.cross_entropy(logits2, target, weight=w)))
    assert l10 > l1
    # Sum over resolutions with lambda: two equal heads count twice, ignored pixels not at all.
    two = float(multires_loss([logits, torch.zeros(1, 2, 1, 2)], target, omega=1.0, lam=1.0))
    assert two == pytest.approx(2 * ce)
    ign = torch.tensor([[[0, -1, -1, 1]]])
    assert float(multires_loss([logits], ign, omega=3.0)) == pytest.approx(ce)
    assert class_weight_from_counts(2500, 100, cap=25.0) == 25.0
    assert class_weight_from_counts(900, 100, cap=25.0) == 9.0
    assert class_weight_from_counts(10, 100, cap=25.0) == 1.0


def test_small_object_pixels_weigh_more_in_the_loss():
    """Target 2 (a small object's movable pixel) is movable to the loss and the downsampling, with
    ``small_weight`` times the weight of a movable pixel: weight 1 is the plain loss, and a larger one
    moves the loss towards that pixel's cross-entropy."""
    torch.manual_seed(0)
    logits = [torch.randn(1, 2, 4, 4), torch.randn(1, 2, 2, 2)]
    plain = torch.tensor([[[0, 1, -1, 0], [0, 0, 1, 1], [0, -1, 0, 0], [1, 0, 0, 0]]])
    marked = plain.clone()
    marked[0, 1, 2] = 2  # one pixel of a pedestrian
    ds = downsample_target(marked, (2, 2))
    assert ds[0, 0, 1] == 2 and torch.equal(ds.clamp(max=1), downsample_target(plain, (2, 2)))
    base = multires_loss(logits, plain, 5.0)
    assert torch.allclose(multires_loss(logits, marked, 5.0, small_weight=1.0), base, atol=1e-6)
    heavy = multires_loss(logits, marked, 5.0, small_weight=1000.0)
    # at a huge weight each resolution's loss is that of the marked pixel (and its coarse pixel) alone
    own = sum(F.cross_entropy(lg[..., r:r + 1, c:c + 1], torch.ones(1, 1, 1, dtype=torch.long))
              for lg, (r, c) in zip(logits, ((1, 2), (0, 1)), strict=True))
    assert abs(float(heavy) - float(own)) < 0.05 * float(own) and abs(float(heavy - base)) > 1e-3
