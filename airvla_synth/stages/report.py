"""The run report: ``<work>/report/``, with ``report.json`` and the PNGs people look at.

- ``trajectories.png``: the flown paths of the attempts over the scene (top and side views;
  `airvla_synth.randomize.plots.plot_trajectories`), rejected ones in grey;
- ``draws.png``: histograms of the randomized draws (`plots.plot_draws`);
- ``filmstrip.png``: the three cameras of the first episode, decoded back from the dataset's videos;
- ``compositing.png``: the downward view before / after the gripper is composited and the external
  view with the drone (`airvla_synth.compositing.preview`);
- ``recovery.png``: the recovery content of the episodes (clearance to the gate frame, crossing
  points over the opening, deviation from the nominal path and the time back on it, tracking error);
- ``timing.png``: seconds per stage, and per episode split into trajectory, render, composite, encode.

A picture that fails is named under ``png_errors`` and does not fail the run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from airvla_synth.artifacts import (
    StageInputs,
    StageResult,
    atomic_write_bytes,
    atomic_write_json,
    read_stamp,
    run_stage,
)
from airvla_synth.compositing.composite import composite_episode
from airvla_synth.compositing.library import load_library
from airvla_synth.compositing.preview import write_compositing_preview
from airvla_synth.dynamics.state import POSITION
from airvla_synth.episode import sample_frames
from airvla_synth.export.lerobot import decode_episode_frames
from airvla_synth.export.schema import dataset_schema
from airvla_synth.figures import save_figure, subplots, write_filmstrip
from airvla_synth.randomize.plans import placed_scene
from airvla_synth.randomize.plots import Track, plot_draws, plot_recovery, plot_trajectories
from airvla_synth.randomize.recovery import recovery_summary
from airvla_synth.randomize.trajectory_files import read_attempt
from airvla_synth.render.api import render_batch
from airvla_synth.scene.cameras import CameraRig
from airvla_synth.scene.spec import load_scene
from airvla_synth.splats.ply import load_ply
from airvla_synth.stages.episodes import BatchPaths, read_journal, rejected_reasons

EPISODE_STEPS = ("trajectory", "render", "composite", "encode")
REPORT_DIR = "report"
REPORT_NAME = "report.json"


@dataclass
class RunResult:
    """Where a run's outputs are and how long each stage took (s)."""

    dataset: Path
    report: Path | None
    """``<work>/report/report.json`` (`report_path`); None when the run wrote no report (``--no-report``,
    ``export``)."""
    episodes: int
    frames: int
    attempts: int
    rejected: dict[str, int]
    stage_seconds: dict[str, float] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)
    executor: str = ""
    workers: int = 1
    plan: str = ""
    """The local worker plan the episodes stage ran (`WorkerPlan.describe`: processes x threads and why)."""
    accepted_now: int = 0
    """Episodes this run produced (not read from the journal)."""
    schema: str = ""
    """Where the dataset's schema came from and the action meaning (`DatasetSchema.describe`)."""
    training_set: Path | None = None
    """``<work>/training_set`` when ``export.merge_with`` merged a real dataset with the synthetic one."""


def episode_step_seconds(outcomes) -> dict[str, float]:
    """Total seconds of each per-episode step over the journaled attempts (rejected rollouts'
    trajectory time counts too)."""
    totals = dict.fromkeys(EPISODE_STEPS, 0.0)
    for o in outcomes.values():
        for k in EPISODE_STEPS:
            totals[k] += float(o.timings.get(k, 0.0))
    return totals


def plot_timing(stage_seconds: dict[str, float], step_seconds: dict[str, float], path: Path) -> Path:
    """Horizontal bars: seconds per pipeline stage, and per-episode steps summed over episodes."""
    fig, axes = subplots(1, 2, figsize=(10, 3.2), dpi=110)
    for ax, data, title in ((axes[0], stage_seconds, "stages (wall clock)"),
                            (axes[1], step_seconds, "episode steps (summed over workers)")):
        names = list(data)
        ax.barh(names, [data[n] for n in names], color="tab:blue")
        ax.invert_yaxis()
        ax.set_xlabel("seconds")
        ax.set_title(title, fontsize=10)
        for i, n in enumerate(names):
            ax.text(data[n], i, f" {data[n]:.1f}", va="center", fontsize=8)
    return save_figure(fig, path, dpi=110, tight=True)


def _tracks(paths: BatchPaths, outcomes, spec) -> tuple[list[Track], list[dict]]:
    tracks, draws = [], []
    for k in sorted(outcomes):
        traj = read_attempt(paths.trajectories, k)
        if traj is None:
            continue
        d = traj.synthesis.get("draws") or {}
        if traj.x is not None:
            pose = d.get("gate_pose")
            gate = placed_scene(spec, pose).gate if pose else None
            tracks.append(Track(np.asarray(traj.x)[:, POSITION], str(d.get("kind", "nominal")), traj.accepted, gate))
        if d:
            draws.append(d)
    return tracks, draws


def _compositing_preview(config, paths: BatchPaths, attempt: int, splat: Path, library: Path, external,
                         frame_idx: list[int], out: Path) -> Path | None:
    """Re-render the first episode's downward view at the filmstrip's frames, before / after compositing."""
    traj = read_attempt(paths.trajectories, attempt)
    if traj is None or traj.x is None:
        return None
    frames = sample_frames(traj.t, traj.x, traj.gripper_aperture, traj.gripper_command, config.fps,
                           setpoint=traj.setpoint)
    idx = np.asarray(frame_idx, dtype=int)
    rig = CameraRig.from_spec(load_scene(config.scene).cameras)
    cams = [rig.camera("downward", frames.T_WB[i], config.image_size) for i in idx]
    raw = np.stack([r.rgb for r in render_batch(load_ply(splat), cams, backend=config.render.backend,
                                                 background=tuple(config.render.background))])
    after = composite_episode(raw, frames.aperture[idx], load_library(library), config.compositing.feather_px,
                              mode=config.compositing.lookup)
    return write_compositing_preview(out, raw, after, external=external, apertures=frames.aperture[idx],
                                     max_frames=len(idx),
                                     title=f"episode 0 (attempt {attempt}), frames {list(map(int, idx))}")


class Pictures:
    """The report's PNGs as they are drawn: each picture's path (where it lands in ``<work>/report/``) or,
    when drawing it raised, the error; a picture that fails must not sink the run."""

    def __init__(self, final_dir: Path):
        self.final_dir = final_dir
        self.pngs: dict[str, str] = {}
        self.problems: dict[str, str] = {}

    def draw(self, name: str, fn) -> None:
        """Call ``fn() -> the PNG written (or None: nothing to draw)`` and record what came of it."""
        try:
            path = fn()
            if path is not None:
                self.pngs[name] = str(self.final_dir / Path(path).name)
        except Exception as exc:  # noqa: BLE001 - a picture that fails must not sink the run
            self.problems[name] = f"{type(exc).__name__}: {exc}"


def _recovery_rows(paths: BatchPaths, chosen: list[int]) -> list[dict]:
    """The recovery metrics (and kind) of each chosen episode that has them."""
    return [{**(m.get("recovery") or {}), "kind": t.synthesis.get("kind")}
            for k in chosen if (t := read_attempt(paths.trajectories, k)) is not None
            and (m := t.synthesis.get("metrics") or {}).get("recovery")]


def _draw_episode_pictures(pictures: Pictures, config, result: RunResult, chosen: list[int], paths: BatchPaths,
                           outcomes, recovery_rows: list[dict], splat: Path, library: Path, png_dir: Path) -> None:
    """trajectories.png, draws.png, filmstrip.png, compositing.png and recovery.png into ``png_dir``."""
    spec = load_scene(config.scene)
    tracks, draws = _tracks(paths, outcomes, spec)
    pictures.draw("trajectories", lambda: plot_trajectories(spec, tracks, png_dir / "trajectories.png",
                                                            title=f"{config.scene}: {len(chosen)} episodes"))
    if draws:
        pictures.draw("draws", lambda: plot_draws(draws, png_dir / "draws.png", title=f"{config.scene}: draws"))
    if chosen:
        film: dict = {}
        film_idx: list[int] = []

        def filmstrip():
            images, idx = decode_episode_frames(result.dataset, config.export, 0)
            film.update(images)
            film_idx.extend(idx)
            return write_filmstrip({c: list(v) for c, v in film.items()}, png_dir / "filmstrip.png",
                                   titles=[f"frame {k}" for k in idx],
                                   suptitle=f"{config.scene}: episode 0 (decoded)", cell_inches=1.6)

        pictures.draw("filmstrip", filmstrip)
        if film:
            pictures.draw("compositing", lambda: _compositing_preview(config, paths, chosen[0], splat, library,
                                                                      film.get("external"), film_idx,
                                                                      png_dir / "compositing.png"))
    if recovery_rows:
        pictures.draw("recovery", lambda: plot_recovery(recovery_rows, spec, config.vehicle.radius,
                                                        png_dir / "recovery.png",
                                                        title=f"{config.scene}: recovery content of "
                                                              f"{len(recovery_rows)} episodes"))


def report_document(config, result: RunResult, chosen: list[int], outcomes, recovery_rows: list[dict],
                    stage_seconds: dict[str, float], steps: dict[str, float], pictures: Pictures) -> dict:
    """The content of ``report.json`` (JSON values)."""
    flown = len(outcomes)
    accepted = sum(o.accepted for o in outcomes.values())
    rejected = rejected_reasons(outcomes)
    return {
        "scene": config.scene,
        "config_sources": list(config.sources),
        "seed": config.seed,
        "resolution": config.resolution,
        "fps": config.fps,
        "episodes_requested": config.episodes,
        "episodes": result.episodes,
        "frames": result.frames,
        "dataset": str(result.dataset),
        "dataset_layout": config.export.layout,
        "dataset_schema": dataset_schema(config.export, config.image_size).summary(),
        "training_set": str(result.training_set) if result.training_set else None,
        "episode_attempts": chosen,
        "attempts_flown": flown,
        "attempts_accepted": accepted,
        "acceptance_rate": accepted / flown if flown else None,
        "rejected": rejected,
        "rejection_rate": {k: v / flown for k, v in rejected.items()} if flown else {},
        "recovery": recovery_summary(recovery_rows),
        "executor": result.executor,
        "workers": result.workers,
        "stage_seconds": stage_seconds,
        "skipped_stages": result.skipped,
        "episode_step_seconds": steps,
        "episodes_per_hour": (3600.0 * result.accepted_now / stage_seconds["episodes"]
                              if result.accepted_now and stage_seconds.get("episodes") else None),
        "wall_seconds": sum(stage_seconds.values()),
        "pngs": pictures.pngs,
        "png_errors": pictures.problems,
    }


def report_path(work: Path) -> Path:
    """Where a run's ``report.json`` is published: ``<work>/report.json`` (the run's artifact, beside the
    dataset; `publish_report` copies it there from the report stage's own ``<work>/report/report.json``)."""
    return Path(work) / REPORT_NAME


def publish_report(work: Path) -> Path:
    """Copy the report stage's ``<work>/report/report.json`` to `report_path` (atomically) and return it.
    Called by the run chain, which owns ``<work>``; the report stage writes only inside ``<work>/report/``."""
    target = report_path(work)
    atomic_write_bytes(target, (Path(work) / REPORT_DIR / REPORT_NAME).read_bytes())
    return target


def report_stage(config, result: RunResult, chosen: list[int], splat: Path, library: Path,
                 depends_on: tuple[StageResult, ...] = ()) -> StageResult:
    """Write ``<work>/report/`` (the PNGs and ``report.json``); skipped when the stages it reports on
    (``depends_on``: their stamps) are unchanged."""
    work = config.work_path
    paths = BatchPaths.of(config)

    def build(png_dir: Path) -> dict:
        start = time.perf_counter()
        outcomes = read_journal(paths)
        pictures = Pictures(work / REPORT_DIR)
        recovery_rows = _recovery_rows(paths, chosen)
        _draw_episode_pictures(pictures, config, result, chosen, paths, outcomes, recovery_rows, splat, library,
                               png_dir)
        steps = episode_step_seconds(outcomes)
        stage_seconds = dict(result.stage_seconds)
        stage_seconds["report"] = time.perf_counter() - start
        pictures.draw("timing", lambda: plot_timing(stage_seconds, steps, png_dir / "timing.png"))
        stage_seconds["report"] = time.perf_counter() - start
        report = report_document(config, result, chosen, outcomes, recovery_rows, stage_seconds, steps, pictures)
        atomic_write_json(png_dir / REPORT_NAME, report)
        return {"pngs": sorted(pictures.pngs), "png_errors": pictures.problems}

    stamps = [(r.name, read_stamp(r.path).get("inputs")) for r in depends_on]
    inputs = StageInputs(values=(stamps, chosen, config.scene, config.fps, config.resolution, config.render,
                                 config.compositing, config.export, config.vehicle.radius),
                         files=(Path(splat), Path(library)),
                         code=("airvla_synth.stages.report",))
    return run_stage("report", work / REPORT_DIR, inputs, build)
