"""Configuration: YAML files in ``configs/``, one per stage, validated on load.

Every file ``configs/<section>.yaml`` is validated by the pydantic model registered for
``<section>`` in :data:`SECTIONS`, then against the physical ranges of
:mod:`slam_movable.config_rules`; an unknown, mistyped or out-of-range key is a :class:`ConfigError`
that names the key and the file. A user file given with ``--config`` overrides any subset of
sections and keys::

    sim:
      frames: 200
    paper:
      fusion:
        cluster_threshold: 0.15

The paper's constants live in ``configs/paper.yaml`` (section and value in a comment) and are read by
code as ``cfg.paper.fusion.cluster_threshold`` -- never typed a second time.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Callable
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, cast

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, ValidationError, model_validator

from slam_movable.config_rules import check_ranges
from slam_movable.errors import ConfigError

if TYPE_CHECKING:  # the later stages' models, for the typed sections of Config (imported lazily at run time)
    from slam_movable.eval.config import ExecutionConfig
    from slam_movable.features.config import FeaturesConfig
    from slam_movable.graph.config import GraphConfig
    from slam_movable.localization.config import LocalizationConfig
    from slam_movable.mapping.config import MappingConfig
    from slam_movable.odometry.config import OdometryConfig
    from slam_movable.segmentation.config import SegmentationConfig
    from slam_movable.sim.config import SimConfig
    from slam_movable.viz.config import VizConfig

_REPO_CONFIGS = Path(__file__).resolve().parent.parent / "configs"
# Where a wheel install puts the same files (pyproject.toml: [tool.setuptools.data-files]).
_INSTALLED_CONFIGS = Path(sys.prefix) / "share" / "slam-movable" / "configs"


def find_config_dir(env: str | None = None, repo: Path = _REPO_CONFIGS,
                    installed: Path = _INSTALLED_CONFIGS) -> Path:
    """The default config folder: ``$SLAM_MOVABLE_CONFIG_DIR`` when set, else ``configs/`` next to the
    package (a checkout or an editable install), else the copy a wheel installed under
    ``<prefix>/share/slam-movable/configs``."""
    if env:
        return Path(env)
    if repo.is_dir() or not installed.is_dir():
        return repo
    return installed


CONFIG_DIR = find_config_dir(os.environ.get("SLAM_MOVABLE_CONFIG_DIR"))


class Strict(BaseModel):
    """Base for config sections: unknown keys are errors, values are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)


# ---------------------------------------------------------------- paper.yaml
class FrontViewPaper(Strict):
    height: int
    width: int
    azimuth_half_fov_deg: float
    azimuth_step_deg: float
    channels: int
    first_kernel: tuple[int, int]
    first_stride: tuple[int, int]
    downsamplings: int
    n_losses: int
    class_weight: float


class BirdsEyePaper(Strict):
    length_m: float
    width_m: float
    cell_m: float
    height: int
    width: int
    channels: int
    levels: int
    n_losses: int
    class_weight: float


class TrainingPaper(Strict):
    batch_size: int
    iterations: int
    learning_rate: float
    lr_halve_after: int
    lr_halve_every: int
    adam_betas: tuple[float, float]
    flip_probability: float
    loss_lambda: float


class FusionPaper(Strict):
    cluster_min_points: int
    bev_weight: float
    fv_weight: float
    cluster_threshold: float
    removal_radius_m: float


class LocalizationPaper(Strict):
    init_rotation_step_deg: float
    init_fitness_max: float
    reloc_fitness_max: float


class MappingPaper(Strict):
    drop_ground_features: bool


class Table1Paper(Strict):
    #: GT-Map sequence -> the sequences localized in it (Sec. IV-B, Table I)
    pairs: dict[str, list[str]]


class PaperConfig(Strict):
    front_view: FrontViewPaper
    birds_eye_view: BirdsEyePaper
    training: TrainingPaper
    fusion: FusionPaper
    localization: LocalizationPaper
    mapping: MappingPaper
    table1: Table1Paper


# ---------------------------------------------------------------- sensor.yaml
class SensorModel(Strict):
    """One entry of ``sensor.models``: the geometry a range image needs (the laser table as two linear
    blocks, top to bottom; columns per turn)."""

    n_lasers: int
    upper_block_deg: tuple[float, float]
    lower_block_deg: tuple[float, float]
    columns: int
    ground_rows: int | None = None  # rows that may hold ground (features.ground.ground_rows otherwise)


class RingsFromOrder(Strict):
    """Rings and per-point times of scans that store neither, from their point order
    (:mod:`slam_movable.io.rings`)."""

    enabled: bool
    min_share: float  # the fewest laser turns accepted, as a share of n_lasers (a camera crop: 0.72)
    jitter_deg: float
    jump_deg: float
    far_m: float
    spin: Literal["clockwise", "counterclockwise"]  # seen from above: sets the per-point times


class SensorGps(Strict):
    """``sensor.gps``: what a GPS fix must be to be used (checked where fixes are read, and against the
    map before ``localize`` / ``extend-map`` run; docs/formats.md "Bad input and output paths")."""

    altitude_m: tuple[float, float]  # [lowest, highest] altitude of a fix (m, WGS84 ellipsoid)
    max_map_distance_m: float  # a run whose every fix lies farther than this from the map is refused


class SensorConfig(Strict):
    name: str
    # sensor.models[model] replaces name, n_lasers, the blocks, columns and azimuth step when given
    model: str | None = None
    models: dict[str, SensorModel] = {}
    ground_rows: int | None = None
    n_lasers: int
    upper_block_deg: tuple[float, float]
    lower_block_deg: tuple[float, float]
    azimuth_step_deg: float
    columns: int
    rate_hz: float
    mount_height_m: float
    min_range_m: float
    max_range_m: float
    range_noise_m: float
    rings_from_order: RingsFromOrder
    #: points farther than this from the sensor are not measurements: dropped where scans are read
    max_point_range_m: float
    gps: SensorGps
    # null: what the reader knows of its data set (KITTI odometry / SemanticKITTI scans are compensated;
    # KITTI raw / tracking, folders and bags are not); true / false: the user's word for these scans
    motion_compensated: bool | None = None

    @model_validator(mode="before")
    @classmethod
    def _apply_model(cls, data: Any) -> Any:
        if not isinstance(data, dict) or not data.get("model"):
            return data
        models = data.get("models") or {}
        name = data["model"]
        if name not in models:
            raise ValueError(f"model '{name}' is not in sensor.models (have: {', '.join(models) or 'none'})")
        m = SensorModel.model_validate(models[name]).model_dump()
        return {**data, **m, "name": name, "azimuth_step_deg": 360.0 / m["columns"]}

    def model_table(self, name: str) -> SensorConfig:
        """This sensor with the geometry of ``models[name]``."""
        return SensorConfig.model_validate({**self.model_dump(), "model": name})

    @cached_property
    def elevations_deg(self) -> np.ndarray:
        """(n_lasers,) elevation of each laser, row 0 = top, strictly decreasing."""
        half = self.n_lasers // 2
        upper = np.linspace(self.upper_block_deg[0], self.upper_block_deg[1], half)
        lower = np.linspace(self.lower_block_deg[0], self.lower_block_deg[1], self.n_lasers - half)
        return np.concatenate([upper, lower])

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


# Section name -> "module:Model". Models of later stages live beside their code and are imported
# lazily, so that loading the config does not import torch or gtsam.
SECTIONS: dict[str, str] = {
    "paper": "slam_movable.config:PaperConfig",
    "sensor": "slam_movable.config:SensorConfig",
    "sim": "slam_movable.sim.config:SimConfig",
    "segmentation": "slam_movable.segmentation.config:SegmentationConfig",
    "features": "slam_movable.features.config:FeaturesConfig",
    "odometry": "slam_movable.odometry.config:OdometryConfig",
    "graph": "slam_movable.graph.config:GraphConfig",
    "localization": "slam_movable.localization.config:LocalizationConfig",
    "mapping": "slam_movable.mapping.config:MappingConfig",
    "execution": "slam_movable.eval.config:ExecutionConfig",
    "viz": "slam_movable.viz.config:VizConfig",
}


def _model(section: str) -> type[BaseModel]:
    module, name = SECTIONS[section].split(":")
    return getattr(importlib.import_module(module), name)


def _read_yaml(path: Path) -> dict[str, Any]:
    """The mapping a config file holds; a ConfigError names the file when it cannot be read, is not
    UTF-8 text (a binary file), or is not YAML."""
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config ({exc.strerror or exc})") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a YAML config file: not UTF-8 text (byte "
                          f"0x{exc.object[exc.start]:02x} at offset {exc.start}); is it a binary "
                          f"file?") from None
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
    except RecursionError:
        raise ConfigError(f"{path}: not a YAML config file: nested too deeply") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config file must hold a mapping of keys, not {type(data).__name__}")
    return data


def _merge(base: dict[str, Any], over: dict[str, Any], path: Path, prefix: str = "") -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if key not in base:
            raise ConfigError(f"{path}: unknown key '{prefix}{key}'")
        if isinstance(value, dict) and isinstance(base[key], dict):
            out[key] = _merge(base[key], value, path, f"{prefix}{key}.")
        else:
            out[key] = value
    return out


def _validate(section: str, data: dict[str, Any], path: Path,
              where: Callable[[str], Path] | None = None) -> BaseModel:
    """The section's model (schema), then its physical ranges (:mod:`slam_movable.config_rules`);
    ``where(dotted key)`` is the file that set a key (default: ``path``)."""
    try:
        model = _model(section).model_validate(data)
    except ValidationError as exc:
        problems = []
        for err in exc.errors():
            key = ".".join(str(p) for p in err["loc"])
            what = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
            problems.append(f"'{section}.{key}': {what}")
        raise ConfigError(f"{path}: " + "; ".join(problems)) from None
    check_ranges(section, model.model_dump(), where or (lambda _key: path))
    return model


def _dotted(values: dict[str, Any], prefix: str) -> set[str]:
    out = set()
    for k, v in values.items():
        out.add(f"{prefix}{k}")
        if isinstance(v, dict):
            out |= _dotted(v, f"{prefix}{k}.")
    return out


def _origin(default: Path, user: Path | None, user_keys: set[str]) -> Callable[[str], Path]:
    """The file that set a dotted key: the user file when it names the key (or a list item of it)."""
    def where(key: str) -> Path:
        base = key.split("[")[0]
        return user if user is not None and base in user_keys else default
    return where


class Config:
    """All sections, each a validated, frozen pydantic model: ``cfg.paper``, ``cfg.sensor``, ...

    Each section is a typed property (``cfg.graph`` is a :class:`~slam_movable.graph.config.GraphConfig`,
    so ``cfg.graph.height.ground_sigma_m`` is a ``float`` to a type checker); :meth:`section` looks one
    up by name."""

    def __init__(self, sections: dict[str, BaseModel], sources: dict[str, Path]):
        self._sections = sections
        self.sources = sources

    def section(self, name: str) -> BaseModel:
        """The section called ``name`` (an :class:`AttributeError` naming the known ones when absent)."""
        sections = self.__dict__.get("_sections", {})
        if name in sections:
            return sections[name]
        raise AttributeError(f"config has no section '{name}' (have: {', '.join(sorted(sections))})")

    if not TYPE_CHECKING:  # a misspelt section at run time gets the same message; a checker flags it
        def __getattr__(self, name: str) -> BaseModel:
            return self.section(name)

    @property
    def paper(self) -> PaperConfig:
        return cast("PaperConfig", self.section("paper"))

    @property
    def sensor(self) -> SensorConfig:
        return cast("SensorConfig", self.section("sensor"))

    @property
    def sim(self) -> SimConfig:
        return cast("SimConfig", self.section("sim"))

    @property
    def segmentation(self) -> SegmentationConfig:
        return cast("SegmentationConfig", self.section("segmentation"))

    @property
    def features(self) -> FeaturesConfig:
        return cast("FeaturesConfig", self.section("features"))

    @property
    def odometry(self) -> OdometryConfig:
        return cast("OdometryConfig", self.section("odometry"))

    @property
    def graph(self) -> GraphConfig:
        return cast("GraphConfig", self.section("graph"))

    @property
    def localization(self) -> LocalizationConfig:
        return cast("LocalizationConfig", self.section("localization"))

    @property
    def mapping(self) -> MappingConfig:
        return cast("MappingConfig", self.section("mapping"))

    @property
    def execution(self) -> ExecutionConfig:
        return cast("ExecutionConfig", self.section("execution"))

    @property
    def viz(self) -> VizConfig:
        return cast("VizConfig", self.section("viz"))

    def sections(self) -> dict[str, BaseModel]:
        return dict(self._sections)

    def to_dict(self) -> dict[str, Any]:
        return {name: model.model_dump(mode="json") for name, model in self._sections.items()}

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    def replace(self, section: str, **changes: Any) -> Config:
        """A copy with some keys of one section changed (validated again)."""
        data = _merge(self._sections[section].model_dump(), changes, Path("<replace>"))
        sections = dict(self._sections)
        sections[section] = _validate(section, data, Path("<replace>"))
        return Config(sections, self.sources)


def load_config(user_file: Path | str | None = None, config_dir: Path | str | None = None) -> Config:
    """Load every ``configs/*.yaml``, then apply the optional user override file."""
    cdir = Path(config_dir) if config_dir is not None else CONFIG_DIR
    if not cdir.is_dir():
        raise ConfigError(f"{cdir}: config folder not found (set SLAM_MOVABLE_CONFIG_DIR)")
    raw: dict[str, dict[str, Any]] = {}
    sources: dict[str, Path] = {}
    defaults: dict[str, Path] = {}
    for path in sorted(cdir.glob("*.yaml")):
        if path.stem not in SECTIONS:
            raise ConfigError(f"{path}: unknown config section '{path.stem}' (known: {', '.join(SECTIONS)})")
        raw[path.stem] = _read_yaml(path)
        sources[path.stem] = defaults[path.stem] = path
    upath, user_keys = None, set()
    if user_file is not None:
        upath = Path(user_file)
        for section, values in _read_yaml(upath).items():
            if section not in raw:
                raise ConfigError(f"{upath}: unknown key '{section}' (sections: {', '.join(raw)})")
            if not isinstance(values, dict):
                raise ConfigError(f"{upath}: section '{section}' must be a mapping")
            raw[section] = _merge(raw[section], values, upath, f"{section}.")
            sources[section] = upath
            user_keys |= _dotted(values, f"{section}.")
    sections, errors = {}, []
    for name, data in raw.items():  # every section checked, every problem reported at once
        try:
            sections[name] = _validate(name, data, sources[name], _origin(defaults[name], upath, user_keys))
        except ConfigError as exc:
            errors.append(str(exc))
    if errors:
        raise ConfigError("; ".join(errors))
    return Config(sections, sources)


_DEFAULT: Config | None = None


def default_config() -> Config:
    """The shipped configuration (cached)."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = load_config()
    return _DEFAULT
