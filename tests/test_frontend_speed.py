"""The front-end's faster code paths against the plain formulations they replace (bit-identical results)."""

from __future__ import annotations

import numpy as np
import pytest
from scenes.synthetic import parking_lot, render
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from slam_movable.config import default_config
from slam_movable.features.extractor import FeatureExtractor, voxel_centroids
from slam_movable.features.range_image import RangeImage, columns_from_azimuth
from slam_movable.features.range_segments import _beta_ok, segment
from slam_movable.odometry.odometry import KdTree, _dot3, _null_vector, _pca, sym3_eig
from slam_movable.types import make_pose


@pytest.fixture(scope="module")
def cfg():
    return default_config()


@pytest.fixture(scope="module")
def scan(cfg):
    return render(parking_lot(seed=0), cfg.sensor, make_pose(t=[-20.0, 0.0, cfg.sensor.mount_height_m]),
                  velocity=np.array([0, 0, 0.01, 0.5, 0, 0]), seed=0)


def _segment_whole_image(range_img, candidates, elevations_deg, azimuth_step_deg, cfg):
    """The former formulation: the pair graph over every pixel of the image (COO -> CSR)."""
    rows_n, cols_n = range_img.shape
    tan_t = float(np.tan(np.radians(cfg.theta_deg)))
    r = np.where(candidates, range_img, np.nan).astype(np.float32)
    node = np.arange(rows_n * cols_n, dtype=np.int32).reshape(rows_n, cols_n)
    ah = np.radians(azimuth_step_deg)
    with np.errstate(invalid="ignore"):
        h_ok = candidates & np.roll(candidates, -1, axis=1) & _beta_ok(r, np.roll(r, -1, axis=1), np.sin(ah),
                                                                       np.cos(ah), tan_t)
        av = np.radians(np.abs(np.diff(elevations_deg)))[:, None]
        v_ok = candidates[:-1] & candidates[1:] & _beta_ok(r[:-1], r[1:], np.sin(av), np.cos(av), tan_t)
    src = np.concatenate([node[h_ok], node[:-1][v_ok]])
    dst = np.concatenate([np.roll(node, -1, axis=1)[h_ok], node[1:][v_ok]])
    n = rows_n * cols_n
    graph = coo_matrix((np.ones(len(src), dtype=np.int8), (src, dst)), shape=(n, n))
    _, comp = connected_components(graph.tocsr(), directed=True, connection="weak")
    return np.where(candidates, comp.reshape(rows_n, cols_n), -1)


def test_segment_labels_equal_the_whole_image_graph(cfg, scan):
    ex = FeatureExtractor(cfg)
    img = ex.range_image(scan)
    ground = ex.ground(img)
    cand = img.valid & ~ground
    labels, kept = ex.segments(img, ground)
    ref = _segment_whole_image(img.range, cand, ex.elevations, cfg.sensor.azimuth_step_deg,
                               cfg.features.segment)
    assert np.array_equal(labels, ref)
    assert kept.any() and not kept[~cand].any()
    # no candidates at all
    labels, kept = segment(img.range, np.zeros_like(cand), ex.elevations, cfg.sensor.azimuth_step_deg,
                           cfg.features.segment)
    assert (labels == -1).all() and not kept.any()


def test_range_image_gathers_and_scatters_keep_every_point(cfg, scan):
    img = FeatureExtractor(cfg).range_image(scan)
    assert isinstance(img, RangeImage)
    idx = img.index[img.valid]
    assert np.array_equal(img.xyz[img.valid], scan.xyz[idx])
    assert np.array_equal(img.range[img.valid], np.sqrt(np.einsum("ij,ij->i", scan.xyz[idx], scan.xyz[idx])))
    # a scan with invalid points takes the gather path: the same pixels for the valid ones
    pts = scan.points.copy()
    pts[::7, :3] = np.nan
    frame = type(scan)(0, 0.0, pts, rings=scan.rings)
    img2 = FeatureExtractor(cfg).range_image(frame)
    assert np.array_equal(img2.valid, img.valid & (img.index % 7 != 0))


def test_columns_wrap_like_the_modulo():
    xyz = np.array([[-1.0, 0.0, 0.0], [-1.0, -1e-9, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1, 1e-9, 0]],
                   dtype=np.float32)
    col = columns_from_azimuth(xyz, 2000)
    az = np.arctan2(xyz[:, 1], xyz[:, 0])
    ref = np.mod(((np.pi - az) * (2000 / (2.0 * np.pi))).astype(np.int32), 2000)
    assert np.array_equal(col, ref) and (col >= 0).all() and (col < 2000).all()


def test_voxel_centroids_equal_the_row_formulation():
    rng = np.random.default_rng(0)
    xyz = (rng.normal(size=(5000, 3)) * [20.0, 20.0, 2.0]).astype(np.float32)
    key = np.floor(xyz / 0.3).astype(np.int64)
    key -= key.min(axis=0)
    dims = key.max(axis=0) + 1
    _, inv, counts = np.unique((key[:, 0] * dims[1] + key[:, 1]) * dims[2] + key[:, 2], return_inverse=True,
                               return_counts=True)
    ref = np.stack([np.bincount(inv, weights=xyz[:, d]) for d in range(3)], axis=1) / counts[:, None]
    assert np.array_equal(voxel_centroids(xyz, 0.3), ref.astype(np.float32))


def test_kdtree_equals_ckdtree():
    rng = np.random.default_rng(1)
    cloud = rng.normal(size=(3000, 3)) * 10.0
    q = rng.normal(size=(2000, 3)) * 12.0
    tree = KdTree(cloud)
    d, i = tree.query(q, k=5, distance_upper_bound=2.0)
    d_ref, i_ref = cKDTree(cloud).query(q, k=5, distance_upper_bound=2.0)
    assert np.array_equal(np.isfinite(d), np.isfinite(d_ref)) and np.isfinite(d).any() and np.isinf(d).any()
    fin = np.isfinite(d)
    assert np.allclose(d[fin], d_ref[fin], rtol=0, atol=1e-12)
    assert np.array_equal(i, i_ref)  # len(cloud) where beyond the bound, as cKDTree
    d1, _ = tree.query(q, k=1, distance_upper_bound=1.0)
    assert d1.shape == (2000, 1)


def test_per_coordinate_pca_equals_the_stacked_formulation():
    rng = np.random.default_rng(2)
    nb = rng.normal(size=(4000, 5, 3)) * rng.uniform(0.01, 30, size=(4000, 1, 3))
    nb += rng.normal(size=(4000, 1, 3)) * 40
    # the former (M, k, 3) formulation
    mean = nb.mean(axis=1)
    d = nb - mean[:, None, :]
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    cov = ((x * x).mean(1), (y * y).mean(1), (z * z).mean(1), (x * y).mean(1), (x * z).mean(1),
           (y * z).mean(1))
    lam_ref, small_ref, large_ref = sym3_eig(cov)
    m, lam, small, large, dev = _pca(*(np.ascontiguousarray(nb[..., j]) for j in range(3)))
    assert np.array_equal(m, mean) and np.array_equal(lam, lam_ref)
    assert np.array_equal(small, small_ref) and np.array_equal(large, large_ref)
    assert np.array_equal(_dot3(dev, [u[:, None] for u in large.T]), np.einsum("nkj,nj->nk", d, large))
    assert np.array_equal(_dot3(dev, dev), np.einsum("nkj,nkj->nk", d, d))
    # null vectors are unit (or the z fallback)
    v = _null_vector(cov, lam[:, 0])
    assert np.allclose(np.linalg.norm(v, axis=1), 1.0)
