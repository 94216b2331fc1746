"""Config loading: unknown or mistyped keys name the key and the file; dump-config prints everything."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml

from slam_movable.config import CONFIG_DIR, default_config, find_config_dir, load_config
from slam_movable.errors import ConfigError


@pytest.fixture
def cdir(tmp_path: Path) -> Path:
    """A config folder holding copies of the shipped paper.yaml and sensor.yaml only."""
    d = tmp_path / "configs"
    d.mkdir()
    for name in ("paper.yaml", "sensor.yaml"):
        shutil.copy(CONFIG_DIR / name, d / name)
    return d


def test_user_file_overrides_a_key(cdir: Path, tmp_path: Path) -> None:
    user = tmp_path / "mine.yaml"
    user.write_text("sensor:\n  rate_hz: 20.0\npaper:\n  fusion:\n    cluster_threshold: 0.15\n")
    cfg = load_config(user, config_dir=cdir)
    assert cfg.sensor.rate_hz == 20.0 and cfg.sensor.period_s == pytest.approx(0.05)
    assert cfg.paper.fusion.cluster_threshold == 0.15
    assert cfg.sources["sensor"] == user
    base = load_config(config_dir=cdir)
    assert base.sensor.rate_hz == 10.0  # the shipped default stays


def test_unknown_key_in_user_file_names_key_and_file(cdir: Path, tmp_path: Path) -> None:
    user = tmp_path / "typo.yaml"
    user.write_text("sensor:\n  rate_hzz: 20.0\n")
    with pytest.raises(ConfigError, match=r"typo\.yaml: unknown key 'sensor\.rate_hzz'"):
        load_config(user, config_dir=cdir)
    user.write_text("paper:\n  fusion:\n    clustr_threshold: 0.1\n")
    with pytest.raises(ConfigError, match=r"typo\.yaml: unknown key 'paper\.fusion\.clustr_threshold'"):
        load_config(user, config_dir=cdir)
    user.write_text("sensr:\n  rate_hz: 1\n")
    with pytest.raises(ConfigError, match=r"typo\.yaml: unknown key 'sensr'"):
        load_config(user, config_dir=cdir)


def test_mistyped_value_names_key_and_file(cdir: Path, tmp_path: Path) -> None:
    user = tmp_path / "bad.yaml"
    user.write_text("sensor:\n  n_lasers: sixty-four\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: 'sensor\.n_lasers'"):
        load_config(user, config_dir=cdir)


def test_unknown_key_in_shipped_file(cdir: Path) -> None:
    data = yaml.safe_load((cdir / "sensor.yaml").read_text())
    data["colums"] = 2000
    (cdir / "sensor.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"sensor\.yaml: 'sensor\.colums': unknown key"):
        load_config(config_dir=cdir)
    (cdir / "extra.yaml").write_text("a: 1\n")
    with pytest.raises(ConfigError, match=r"extra\.yaml: unknown config section 'extra'"):
        load_config(config_dir=cdir)


def test_not_yaml_and_replace(cdir: Path, tmp_path: Path) -> None:
    user = tmp_path / "broken.yaml"
    user.write_text("sensor: [1, 2\n")
    with pytest.raises(ConfigError, match=r"broken\.yaml: not valid YAML"):
        load_config(user, config_dir=cdir)
    cfg = load_config(config_dir=cdir)
    assert cfg.replace("sensor", columns=1000).sensor.columns == 1000
    with pytest.raises(ConfigError, match=r"unknown key 'colums'"):
        cfg.replace("sensor", colums=1000)


def test_dump_config_cli_prints_every_section(capsys: pytest.CaptureFixture, tmp_path: Path) -> None:
    from slam_movable.cli import main

    assert main(["dump-config"]) == 0
    out = capsys.readouterr().out
    dumped = yaml.safe_load(out)
    assert set(dumped) == set(default_config().to_dict())
    assert dumped["sensor"]["n_lasers"] == 64
    assert dumped["paper"]["localization"]["init_fitness_max"] == 0.4
    user = tmp_path / "typo.yaml"
    user.write_text("sensor:\n  rate_hzz: 1\n")
    assert main(["dump-config", "--config", str(user)]) == 2
    err = capsys.readouterr().err
    assert "typo.yaml" in err and "rate_hzz" in err and "Traceback" not in err


def test_config_folder_of_a_checkout_an_env_var_and_a_wheel_install(tmp_path: Path) -> None:
    repo = tmp_path / "repo" / "configs"
    installed = tmp_path / "prefix" / "share" / "slam-movable" / "configs"
    installed.mkdir(parents=True)
    # a wheel install: no checkout next to the package, the copy under <prefix>/share
    assert find_config_dir(None, repo, installed) == installed
    repo.mkdir(parents=True)
    assert find_config_dir(None, repo, installed) == repo  # a checkout wins
    assert find_config_dir(str(tmp_path / "mine"), repo, installed) == tmp_path / "mine"
    shutil.rmtree(installed)
    shutil.rmtree(repo)
    assert find_config_dir(None, repo, installed) == repo  # neither: load_config names the missing folder


def test_wheel_carries_every_config_file() -> None:
    """pyproject.toml's data-files entry puts every configs/*.yaml where find_config_dir looks."""
    import glob
    import tomllib

    root = Path(__file__).resolve().parent.parent
    meta = tomllib.loads((root / "pyproject.toml").read_text())
    data = meta["tool"]["setuptools"]["data-files"]
    patterns = data["share/slam-movable/configs"]
    shipped = {Path(f).name for pat in patterns for f in glob.glob(str(root / pat))}
    assert shipped == {p.name for p in (root / "configs").glob("*.yaml")} and len(shipped) >= 9
