"""Config values against their physical ranges (slam_movable/config_rules.py): every shipped value
passes, every float key has a rule, and a value out of range is one error naming the file and the key."""

from __future__ import annotations

import shutil
from fnmatch import fnmatchcase
from pathlib import Path

import pytest

from slam_movable.config import CONFIG_DIR, default_config, load_config
from slam_movable.config_rules import RULES, leaves, range_problems, uncovered_keys
from slam_movable.errors import ConfigError


def test_every_shipped_value_is_in_range():
    cfg = load_config()
    for section, data in cfg.to_dict().items():
        assert range_problems(section, data) == [], section


def test_every_float_key_has_a_range_rule():
    assert uncovered_keys(default_config().to_dict()) == []


def test_every_rule_names_a_shipped_key():
    keys = [f"{s}.{k}" for s, d in default_config().to_dict().items() for k, _, _ in leaves(d)]
    stale = [p for p, _ in RULES if not any(fnmatchcase(k, p) for k in keys)]
    assert stale == []


BAD = [
    ("mapping:\n  feature_voxel_m: -0.2\n", "mapping.feature_voxel_m", ">= 0"),
    ("mapping:\n  keyframe_distance_m: 0.0\n", "mapping.keyframe_distance_m", "> 0"),
    ("graph:\n  height:\n    sigma_m: -0.05\n", "graph.height.sigma_m", "standard deviation"),
    ("graph:\n  prior:\n    first_sigmas: [0.001, 0.001, -1, 0.01, 0.01, 0.01]\n", "graph.prior.first_sigmas",
     "item 2"),
    ("paper:\n  training:\n    flip_probability: 1.5\n", "paper.training.flip_probability", "[0, 1]"),
    ("paper:\n  fusion:\n    cluster_threshold: -0.1\n", "paper.fusion.cluster_threshold", "[0, 1]"),
    ("localization:\n  icp:\n    max_iterations: 0\n", "localization.icp.max_iterations", "a count"),
    ("localization:\n  fitness:\n    min_overlap: 2\n", "localization.fitness.min_overlap", "[0, 1]"),
    ("localization:\n  initial:\n    submap_radius_m: .nan\n", "localization.initial.submap_radius_m",
     "finite"),
    ("sim:\n  route:\n    speed_mps: [7.0, 2.0]\n", "sim.route.speed_mps", "min exceeds its max"),
    ("sensor:\n  min_range_m: 200.0\n", "sensor.min_range_m", "exceeds 'sensor.max_range_m'"),
    ("odometry:\n  local_map:\n    voxel_m: -1\n", "odometry.local_map.voxel_m", ">= 0"),
]


@pytest.mark.parametrize(("text", "key", "why"), BAD, ids=[b[1] for b in BAD])
def test_out_of_range_value_names_file_and_key(tmp_path, text, key, why):
    user = tmp_path / "my.yaml"
    user.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(user)
    msg = str(err.value)
    assert f"{user}: '{key}'" in msg and why in msg, msg


def test_every_problem_is_reported_at_once(tmp_path):
    user = tmp_path / "my.yaml"
    user.write_text("mapping:\n  feature_voxel_m: -0.2\npaper:\n  training:\n    flip_probability: 2\n")
    with pytest.raises(ConfigError) as err:
        load_config(user)
    msg = str(err.value)
    assert "mapping.feature_voxel_m" in msg and "paper.training.flip_probability" in msg


def test_the_error_names_the_file_that_set_the_key(tmp_path):
    cdir = tmp_path / "configs"
    shutil.copytree(CONFIG_DIR, cdir)
    text = (cdir / "mapping.yaml").read_text().replace("feature_voxel_m: 0.2", "feature_voxel_m: -0.2")
    (cdir / "mapping.yaml").write_text(text)
    user = tmp_path / "my.yaml"
    user.write_text("mapping:\n  zlib_level: 3\n")  # the user file touches the section, not the key
    with pytest.raises(ConfigError) as err:
        load_config(user, cdir)
    msg = str(err.value)
    assert msg.startswith(f"{cdir / 'mapping.yaml'}: 'mapping.feature_voxel_m'") and str(user) not in msg


def test_replace_checks_ranges_too():
    with pytest.raises(ConfigError, match=r"mapping\.feature_voxel_m"):
        default_config().replace("mapping", feature_voxel_m=-0.2)
    assert default_config().replace("mapping", feature_voxel_m=0.0).mapping.feature_voxel_m == 0.0


def test_cli_reports_a_bad_value_without_traceback(tmp_path, capsys):
    from slam_movable.cli import main

    user = tmp_path / "my.yaml"
    user.write_text("mapping:\n  feature_voxel_m: -0.2\n")
    code = main(["dump-config", "--config", str(user)])
    cap = capsys.readouterr()
    assert code == 2 and "Traceback" not in cap.err and cap.out == ""
    assert f"{user}: 'mapping.feature_voxel_m' = -0.2 must be >= 0" in cap.err


def test_shipped_configs_dir_is_the_one_checked():
    assert Path(CONFIG_DIR).is_dir() and (Path(CONFIG_DIR) / "mapping.yaml").is_file()
