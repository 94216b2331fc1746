"""Front-view and BEV projections: known points and a known box land in the right pixels / cells and
come back to the right points."""

from dataclasses import replace

import numpy as np
import pytest
from scenes.toy import ToyBox, toy_frame

from slam_movable import labels as sk
from slam_movable.config import default_config
from slam_movable.errors import DataError
from slam_movable.segmentation.masks import ground_truth
from slam_movable.segmentation.projection import BevGrid, FrontViewGrid
from slam_movable.types import Frame


@pytest.fixture(scope="module")
def cfg():
    return default_config()


def test_front_view_full_known_points(cfg):
    grid = FrontViewGrid.from_config(cfg, "full")
    assert (grid.height, grid.width) == (64, 2000)
    pts = np.array([[10.0, 0.0, 0.0, 0.5], [0.0, 10.0, 0.0, 0.25], [0.0, -20.0, 1.0, 0.75]], np.float32)
    frame = Frame(0, 0.0, pts, rings=np.array([5, 0, 63], np.int16))
    proj = grid.project(frame)
    rows, cols = np.divmod(proj.index, grid.width)
    # phi = 0 is the middle column, phi = +90 (left) a quarter of the way, phi = -90 three quarters.
    assert list(rows) == [5, 0, 63]
    assert list(cols) == [1000, 500, 1500]
    assert proj.image.shape == (2, 64, 2000)
    assert proj.image[0, 5, 1000] == pytest.approx(10.0 / cfg.segmentation.fv_range_scale_m)
    assert proj.image[1, 63, 1500] == pytest.approx(0.75)
    back = proj.gather(proj.image[1])
    np.testing.assert_allclose(back, pts[:, 3])


def test_front_view_paper_mode_fov(cfg):
    grid = FrontViewGrid.from_config(cfg, "paper")
    assert (grid.height, grid.width) == (cfg.paper.front_view.height, cfg.paper.front_view.width)
    pts = np.array([[10, 0, 0, 0], [10, 10 * np.tan(np.radians(50)), 0, 0], [-10, 0, 0, 0],
                    [10, 10 * np.tan(np.radians(40)), 0, 0]], np.float32)
    proj = grid.project(Frame(0, 0.0, pts, rings=np.array([1, 1, 1, 1], np.int16)))
    assert proj.index[1] == -1 and proj.index[2] == -1  # outside the camera FoV / behind
    assert proj.index[0] % grid.width == grid.width // 2
    assert 0 <= proj.index[3] % grid.width < 10  # 40 deg left: near the left edge


def test_box_lands_in_its_cells_and_back(cfg):
    e = cfg.sensor.elevations_deg
    car = ToyBox((8.0, 4.0, -1.73 + 0.75), (4.2, 1.8, 1.5), 0.4, sk.CAR)
    frame = toy_frame(e, 2000, cfg.sensor.mount_height_m, [car], column_phase=0.0)  # as simulated
    gt = ground_truth(frame)
    assert gt.sum() > 200
    bev = BevGrid.from_config(cfg, "full")
    proj = bev.project(frame)
    target = proj.scatter_labels(gt)
    # Every car point's cell centre lies in the box footprint grown by one cell diagonal.
    rows, cols = np.divmod(proj.index[gt], bev.width)
    cx = bev.x_max - (rows + 0.5) * bev.cell_m
    cy = bev.y_max - (cols + 0.5) * bev.cell_m
    box = frame.boxes[0]
    inside = box.contains(np.column_stack([cx, cy, np.full_like(cx, box.center[2])]),
                          margin=bev.cell_m * 0.75)
    assert inside.all()
    # ... and reading the target back gives 1 on every car point.
    assert np.all(proj.gather(target, fill=-1)[gt] == 1)
    # Front view: the car's pixels span its azimuth interval and read back as movable.
    fv = FrontViewGrid.from_config(cfg, "full")
    fproj = fv.project(frame)
    ftarget = fproj.scatter_labels(gt)
    assert np.all(fproj.gather(ftarget, fill=-1)[gt] == 1)
    phi = np.degrees(np.arctan2(frame.xyz[gt, 1], frame.xyz[gt, 0]))
    cols_expected = np.round((180.0 - phi) * 2000 / 360.0).astype(int) % 2000  # the ray's own column
    np.testing.assert_array_equal(fproj.index[gt] % 2000, cols_expected)
    assert len(np.unique(fproj.index[gt])) == gt.sum()  # one pixel per ray
    np.testing.assert_array_equal(fproj.index[gt] // 2000, frame.rings[gt])
    # BEV channels: occupancy 1 where points fell, heights of the car above the ground.
    occ = proj.image[0].reshape(-1)
    assert np.all(occ[proj.index[proj.index >= 0]] == 1)
    assert proj.image[5].reshape(-1)[proj.index[gt]].max() > 0.6  # max height ~ roof


def test_bev_paper_mode_shape_and_extent(cfg):
    bev = BevGrid.from_config(cfg, "paper")
    assert (bev.height, bev.width) == (cfg.paper.birds_eye_view.height, cfg.paper.birds_eye_view.width)
    idx = bev.cells(np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [59.95, 24.95, 0], [30, -30, 0]]))
    assert idx[0] >= 0 and idx[1] == -1 and idx[2] == 0 and idx[3] == -1


def test_nan_points_and_foreign_sensor(cfg):
    grid = FrontViewGrid.from_config(cfg, "full")
    pts = np.array([[np.nan, 1, 1, 0.1], [10, 0, -1.0, 0.1]], np.float32)
    proj = grid.project(Frame(0, 0.0, pts, rings=np.array([0, 40], np.int16)))
    assert proj.index[0] == -1 and proj.index[1] >= 0
    assert BevGrid.from_config(cfg).project(Frame(0, 0.0, pts)).index[0] == -1
    # No rings: rows from elevation for an HDL-64E-like scan ...
    el = np.radians(cfg.sensor.elevations_deg[[3, 40]])
    pts = np.column_stack([10 * np.cos(el), [0, 0], 10 * np.sin(el), [0, 0]]).astype(np.float32)
    assert list(grid.project(Frame(0, 0.0, pts)).index // grid.width) == [3, 40]
    # ... a clear error for a scan that is not (e.g. a 32-beam unit reaching +15 deg).
    up = np.radians(np.linspace(15, -25, 32))
    pts = np.column_stack([10 * np.cos(up), np.zeros(32), 10 * np.sin(up), np.zeros(32)]).astype(np.float32)
    with pytest.raises(DataError, match=r"vlp.bin #7.*no laser rings"):
        grid.project(Frame(7, 0.0, pts, source="vlp.bin"))
    with pytest.raises(DataError, match="ring 70"):
        grid.project(Frame(1, 0.0, pts[:1], rings=np.array([70], np.int16)))


def test_front_view_columns_centred_on_the_firing_azimuths(cfg):
    """A sweep cast at the sensor's firing azimuths (180 - 0.18 k deg, as the simulator casts it) fills
    one pixel per ray with the configured offset 0.5; with offset 0 (the grid of checkpoints that do
    not record one) rays on the column edges collide, and such a checkpoint still reads as 0."""
    grid = FrontViewGrid.from_config(cfg, "full")
    assert grid.column_offset == cfg.segmentation.fv_column_offset == 0.5
    k = np.arange(grid.width)
    az = np.pi - 2 * np.pi * k / grid.width
    r = np.random.default_rng(0).uniform(3.0, 60.0, grid.width)
    xyz = np.c_[r * np.cos(az), r * np.sin(az), np.zeros(grid.width)]
    frame = Frame(0, 0.0, np.c_[xyz, np.full(grid.width, 0.3)].astype(np.float32),
                  rings=np.full(grid.width, 30, np.int16))
    cols = grid.project(frame).index % grid.width
    assert len(np.unique(cols)) == grid.width  # every ray its own column ...
    assert (np.abs(cols - k) <= 1).all()  # ... its own
    old = dict(grid.to_dict())
    del old["column_offset"]
    legacy = FrontViewGrid.from_dict(old)
    assert legacy.column_offset == 0.0
    back = FrontViewGrid.from_dict(grid.to_dict())  # the search is an inference setting, not stored
    assert replace(back, emitter_search_m=grid.emitter_search_m) == grid
    assert len(np.unique(legacy.project(frame).index)) < 0.9 * grid.width  # edges: collisions


def test_ringless_rows_from_the_rays_origin(cfg):
    """A ringless scan whose rays leave 0.2 m above the points' origin (as KITTI's HDL-64E frames do):
    the search finds that height, and the rows then are the lasers that fired; the same scan cast from
    the origin gives 0; a fixed setting is used as it is."""
    from slam_movable.segmentation.projection import emitter_height

    e = cfg.sensor.elevations_deg
    car = ToyBox((8.0, 4.0, -1.73 + 0.75), (4.2, 1.8, 1.5), 0.4, sk.CAR)
    frame = toy_frame(e, 2000, cfg.sensor.mount_height_m, [car], column_phase=0.0)
    lifted = frame.points.copy()
    lifted[:, 2] += 0.2  # each ray now leaves from (0, 0, 0.2)
    table = np.asarray(e)
    for pts, want in ((frame.points, 0.0), (lifted, 0.2)):
        hd = np.hypot(pts[:, 0], pts[:, 1])
        assert abs(emitter_height(pts, hd, table, (-0.1, 0.4)) - want) <= 0.01
    assert emitter_height(lifted, np.hypot(lifted[:, 0], lifted[:, 1]), table, (0.05, 0.05)) == 0.05
    grid = FrontViewGrid.from_config(cfg, "full")
    assert grid.emitter_search_m == tuple(cfg.segmentation.ringless_emitter_height_m)
    ringless = Frame(0, 0.0, lifted)
    rows = grid.project(ringless).index // grid.width
    near = np.hypot(lifted[:, 0], lifted[:, 1]) < 15  # where the offset moves a laser by rows
    assert np.mean(rows[near] == frame.rings[near]) > 0.97
    naive = FrontViewGrid.from_dict(grid.to_dict())  # a checkpoint's grid: no search
    assert naive.emitter_search_m == (0.0, 0.0)
    assert np.mean(naive.project(ringless).index[near] // grid.width == frame.rings[near]) < 0.5


def test_reflectivity_channels_held_at_zero_and_kept_with_the_grid(cfg):
    """With segmentation.{fv,bev}_reflectivity false the reflectivity channels read 0 whatever the scan
    holds, geometry is untouched, and the switch survives a checkpoint's grid dict (an old dict reads
    true)."""
    pts = np.array([[10.0, 0.5, -1.0, 0.8], [12.0, -1.0, 0.2, 0.3], [20.0, 3.0, 0.0, 0.6]], np.float32)
    frame = Frame(0, 0.0, pts, rings=np.array([40, 30, 33], np.int16))
    off = cfg.replace("segmentation", fv_reflectivity=False, bev_reflectivity=False)
    for kind in (FrontViewGrid, BevGrid):
        on, no = kind.from_config(cfg, "full"), kind.from_config(off, "full")
        assert on.reflectivity and not no.reflectivity
        a, b = on.project(frame), no.project(frame)
        refl = 1 if kind is FrontViewGrid else 2
        assert a.image[refl].max() > 0.25 and not b.image[refl].any()
        others = [c for c in range(a.image.shape[0]) if c != refl]
        np.testing.assert_array_equal(a.image[others], b.image[others])
        np.testing.assert_array_equal(a.index, b.index)
        assert not kind.from_dict(no.to_dict()).reflectivity  # (the row search is no net's setting)
        old = {k: v for k, v in no.to_dict().items() if k != "reflectivity"}
        assert kind.from_dict(old).reflectivity


def test_points_off_the_table_leave_the_front_view_not_the_scan(cfg):
    """A real scan without rings whose near points rise a few degrees off the table (SemanticKITTI: up
    to 6 % of them) is projected: those points get no front-view pixel (they keep the BEV), the rest
    their rows; only a share above ring_fallback_max_outside is another sensor's."""
    grid = FrontViewGrid.from_config(cfg, "full")
    assert grid.max_outside == cfg.segmentation.ring_fallback_max_outside
    grid = replace(grid, emitter_search_m=(0.0, 0.0))  # cast from the origin, as the scan below
    rows = np.repeat(np.arange(64), 50)
    el = np.radians(cfg.sensor.elevations_deg[rows])
    az = np.radians(np.tile(np.linspace(-170, 170, 50), 64))
    xyz = 20.0 * np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    off = np.arange(len(xyz)) % 16 == 0  # 6 % of the points 6 deg above the top laser
    xyz[off, 2] = 20.0 * np.tan(np.radians(cfg.sensor.elevations_deg[0] + 6.0))
    frame = Frame(3, 0.0, np.column_stack([xyz, np.full(len(xyz), 0.3)]).astype(np.float32))
    proj = grid.project(frame)
    assert (proj.index[off] == -1).all()
    assert np.mean(proj.index[~off] // grid.width == rows[~off]) > 0.95
    assert BevGrid.from_config(cfg).project(frame).index[off].min() >= 0  # the BEV still sees them
