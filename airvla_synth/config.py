"""Typed, layered configuration.

Layers, later wins: ``configs/default.yaml`` <- the ``--config`` file (``configs/<name>.yaml``
or any path; a scene's name or folder with no config file of its own stands for ``scene=<it>``) <-
``key=value`` arguments (dotted keys, YAML values). Every default lives in
``configs/default.yaml`` and nowhere else: the dataclasses below declare types and ranges
only. Unknown keys, wrong types and out-of-range values raise `InputError` naming the
file (or "command line") and the dotted field.

Section schemas live beside the stage that uses them (``dynamics/config.py`` ...) and
are composed into `Config` here.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from airvla_synth.authoring.config import SceneCheckConfig
from airvla_synth.batch.config import BatchConfig
from airvla_synth.compositing.config import CompositingConfig
from airvla_synth.dagger.config import DaggerConfig
from airvla_synth.dynamics.config import (
    DisturbanceConfig,
    DynamicsConfig,
    FrameExecution,
    MPCConfig,
    ReferenceConfig,
    SimulationConfig,
    VehicleConfig,
)
from airvla_synth.errors import InputError
from airvla_synth.evaluation.config import EvaluateConfig
from airvla_synth.export import schema
from airvla_synth.export.config import ExportConfig
from airvla_synth.export.dataset_info import encoder_for_codec
from airvla_synth.randomize.config import AttemptConfig, RandomizeConfig
from airvla_synth.reconstruct.config import ColmapConfig, TrainConfig, WalkthroughConfig
from airvla_synth.render.config import RenderConfig
from airvla_synth.scene.cameras import ImageSize, image_size_value
from airvla_synth.scene.spec import SCENES_DIR, find_scene
from airvla_synth.sim.config import SimConfig
from airvla_synth.typed_yaml import (
    COMMAND_LINE,
    bounded,
    build_checked,
    merge_layers,
    nest_key,
    parse_override,
    read_yaml,
)

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
DEFAULT_CONFIG = CONFIG_DIR / "default.yaml"


def resolve_config_path(config: str | Path | None) -> Path | None:
    """A ``--config`` argument: a path, or a name under ``configs/`` (``gate_left``); None for no argument and
    for the name (or path) of a scene that has no config file of its own (`load_config` then runs that scene
    with the defaults, so ``--config my_room`` works for a scene ``scene init`` wrote)."""
    if config is None:
        return None
    path = Path(config)
    if path.is_file():
        return path
    named = CONFIG_DIR / f"{config}.yaml"
    if named.is_file():
        return named
    if find_scene(str(config)) is not None:
        return None
    raise InputError(f"config file not found: neither {path}, {named} nor a scene {config!r} "
                     f"(scenes/{config}/scene.yaml) exists", path)


@dataclass(frozen=True)
class Config:
    """Everything a run needs. Defaults: ``configs/default.yaml``."""

    scene: str
    """Folder name under ``scenes/``, or the path of a scene folder (relative to the current directory, stored
    absolute by `load_config`; `airvla_synth.scene.spec.find_scene`)."""
    seed: int = bounded(ge=0)
    """Run seed; episode k draws from numpy Generator seeded by (seed, k)."""
    episodes: int = bounded(ge=1)
    """Number of accepted episodes to produce."""
    work_dir: str | None
    """Output folder; null -> ``outputs/<scene>``."""
    resolution: int | str = bounded(ge=16, le=4096, convert=image_size_value)
    """Render and dataset image size, px: ``N`` (N x N) or ``"W x H"`` (`image_size`)."""
    splat: str | None
    """A PLY path that replaces the scene's splat source."""
    splat_transform: str | None
    """A transform file (nerfstudio ``dataparser_transforms.json`` or a 4x4 similarity JSON) that brings
    the imported PLY from its trainer's frame into the mocap frame (`airvla_synth.splats.transform`)."""
    capture: str | None
    """A folder with ``images/`` (+ optional ``mocap.csv``) that replaces the scene's capture."""
    seeds: str | list[str] | None
    """Seed flights that replace the scene's ``seeds:``: mocap CSV files, folders of them, LeRobot dataset
    roots (a list, or one string of comma-separated paths; relative to the working directory)."""
    fps: int = bounded(ge=1, le=120)
    """Dataset frame rate, Hz."""
    control_hz: int = bounded(ge=1, le=1000)
    """Simulation / MPC rate, Hz; a multiple of ``fps``."""
    render: RenderConfig
    walkthrough: WalkthroughConfig
    colmap: ColmapConfig
    train: TrainConfig
    vehicle: VehicleConfig
    reference: ReferenceConfig
    mpc: MPCConfig
    simulation: SimulationConfig
    disturbances: DisturbanceConfig
    randomize: RandomizeConfig
    compositing: CompositingConfig
    export: ExportConfig
    batch: BatchConfig
    sim: SimConfig
    evaluate: EvaluateConfig
    dagger: DaggerConfig
    scene_check: SceneCheckConfig
    sources: tuple[str, ...] = ()
    """Files the config was layered from (for the report)."""

    def validate(self, where) -> None:
        if self.control_hz % self.fps:
            raise InputError(f"control_hz ({self.control_hz}) must be a multiple of fps ({self.fps})",
                             *where("fps"))

    @property
    def image_size(self) -> ImageSize:
        """``resolution`` as width x height."""
        return ImageSize.parse(self.resolution)

    @property
    def dynamics(self) -> DynamicsConfig:
        """The sections a reference and a closed-loop flight read (`airvla_synth.dynamics`)."""
        return DynamicsConfig(control_hz=self.control_hz, vehicle=self.vehicle, reference=self.reference,
                              mpc=self.mpc, simulation=self.simulation)

    @property
    def attempt(self) -> AttemptConfig:
        """The sections an episode attempt reads (`airvla_synth.randomize.attempt`)."""
        return AttemptConfig(seed=self.seed, seeds=self.seeds, randomize=self.randomize,
                             disturbances=self.disturbances, dynamics=self.dynamics, execution=self.execution)

    @property
    def execution(self) -> FrameExecution:
        """How a frame command is executed, in the data's flights and the env (`dynamics.executor`)."""
        return FrameExecution(fps=self.fps, coast_s=self.sim.setpoint_coast_s, command_limits=self.sim.command_limits)

    @property
    def work_path(self) -> Path:
        """The run's output folder."""
        return Path(self.work_dir) if self.work_dir else Path("outputs") / Path(self.scene).name

    @property
    def scene_dir(self) -> Path:
        return SCENES_DIR / self.scene

    def replace(self, **changes: Any) -> Config:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("sources", None)
        return d


def load_config(config: str | Path | None = None, overrides: typing.Sequence[str] = ()) -> Config:
    """Layer default.yaml <- ``config`` <- ``key=value`` overrides into a checked `Config`."""
    origins: dict[str, str] = {}
    merged = merge_layers({}, read_yaml(DEFAULT_CONFIG), origins, str(DEFAULT_CONFIG))
    sources = [str(DEFAULT_CONFIG)]
    path = resolve_config_path(config)
    if path is not None:
        merged = merge_layers(merged, read_yaml(path), origins, str(path))
        sources.append(str(path))
    elif config is not None:  # a scene without a config file: that scene, the defaults
        merged = merge_layers(merged, {"scene": str(config)}, origins, f"--config {config}")
    for text in overrides:
        key, value = parse_override(text)
        merged = merge_layers(merged, nest_key(key, value), origins, COMMAND_LINE)
    if overrides:
        sources.append(COMMAND_LINE)
    cfg = build_checked(Config, merged, origins, "", str(path or DEFAULT_CONFIG))
    scene = find_scene(cfg.scene)
    if scene is None:
        known = ", ".join(sorted(p.name for p in SCENES_DIR.iterdir() if (p / "scene.yaml").is_file()))
        raise InputError(f"unknown scene {cfg.scene!r}: no scene.yaml in {cfg.scene} (from the current directory) "
                         f"nor in {SCENES_DIR / cfg.scene} (scenes: {known})",
                         origins.get("scene", str(DEFAULT_CONFIG)), "scene")
    cfg = dataclasses.replace(cfg, scene=scene)
    if cfg.export.match:
        cfg = take_matched_schema(cfg, origins)
    return dataclasses.replace(cfg, sources=tuple(sources))


def take_matched_schema(cfg: Config, origins: dict[str, str]) -> Config:
    """``cfg`` with what ``export.match``'s dataset fixes: ``resolution`` (its downward camera's, else its
    first camera's W x H), ``fps``, ``export.robot_type``, ``export.vcodec`` (an encoder of its codec) and
    ``export.pix_fmt``. Values from config files give way; a different value given on the command line
    is an InputError, as is anything of the dataset that cannot be mapped (`schema.matched_layout`)."""
    layout = schema.matched_layout(cfg.export)
    info = layout.info
    key = layout.keys.images.get("downward") or next(iter(layout.keys.images.values()))
    video = info.video_info(key)
    where = (info.info_path, f"features.{key}.info")
    vcodec = encoder_for_codec(video.get("video.codec", "av1"), cfg.export.vcodec, where)
    taken = {"resolution": image_size_value(layout.image_size), "fps": info.fps}
    for name, value in taken.items():
        mine = getattr(cfg, name)
        if origins.get(name) == COMMAND_LINE and mine != value:
            raise InputError(f"{name}={mine} contradicts export.match, whose dataset has {name} {value} "
                             f"({info.info_path})", COMMAND_LINE, name)
    export = dataclasses.replace(cfg.export, robot_type=info.robot_type, vcodec=vcodec,
                                 pix_fmt=str(video.get("video.pix_fmt") or cfg.export.pix_fmt))
    out = dataclasses.replace(cfg, export=export, **taken)
    if out.control_hz % out.fps:
        raise InputError(f"the matched dataset's fps {out.fps} does not divide control_hz {out.control_hz}: set "
                         f"control_hz to a multiple of it", info.info_path, "fps")
    return out
