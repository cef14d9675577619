"""The run report: ``<work>/report.json`` and the PNGs people look at.

- ``report/trajectories.png``: the flown paths of the attempts over the scene (top and side
  views; `airvla_synth.randomize.plots.plot_trajectories`), rejected ones in grey;
- ``report/draws.png``: histograms of the randomized draws (`plots.plot_draws`);
- ``report/filmstrip.png``: the three cameras of the first episode, decoded back from the
  dataset's videos;
- ``report/compositing.png``: the downward view before / after the gripper is composited and
  the external view with the drone (`airvla_synth.compositing.preview`);
- ``report/timing.png``: seconds per stage, and per episode split into trajectory, render,
  composite and encode.
"""

from __future__ import annotations

import io
import json
import time
from pathlib import Path

import numpy as np

from airvla_synth.artifacts import atomic_write_bytes, atomic_write_json

EPISODE_STEPS = ("trajectory", "render", "composite", "encode")


def episode_step_seconds(batch) -> dict[str, float]:
    """Total seconds of each per-episode step over the attempts the run flew (all attempts, so
    rejected rollouts' trajectory time counts)."""
    totals = dict.fromkeys(EPISODE_STEPS, 0.0)
    for o in batch.outcomes.values():
        for k in EPISODE_STEPS:
            totals[k] += float(o.timings.get(k, 0.0))
    return totals


def _save_png(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def plot_timing(stage_seconds: dict[str, float], step_seconds: dict[str, float], path: Path) -> Path:
    """Horizontal bars: seconds per pipeline stage, and per-episode steps summed over episodes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.2), dpi=110)
    for ax, data, title in ((axes[0], stage_seconds, "stages (wall clock)"),
                            (axes[1], step_seconds, "episode steps (summed over workers)")):
        names = list(data)
        ax.barh(names, [data[n] for n in names], color="tab:blue")
        ax.invert_yaxis()
        ax.set_xlabel("seconds")
        ax.set_title(title, fontsize=10)
        for i, n in enumerate(names):
            ax.text(data[n], i, f" {data[n]:.1f}", va="center", fontsize=8)
    return _save_png(fig, path)


def plot_filmstrip(frames: dict[str, np.ndarray], path: Path, title: str = "", max_frames: int = 8,
                   labels: list[int] | None = None) -> Path:
    """A grid: one row per camera, ``max_frames`` evenly spaced frames (uint8 [F, H, W, 3] each);
    ``labels``: the frame numbers of the given frames (default 0, 1, ...)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(frames)
    n = len(next(iter(frames.values())))
    cols = np.unique(np.linspace(0, n - 1, min(n, max_frames)).round().astype(int))
    fig, axes = plt.subplots(len(names), len(cols), figsize=(1.6 * len(cols), 1.7 * len(names)), dpi=110,
                             squeeze=False)
    for r, name in enumerate(names):
        for c, k in enumerate(cols):
            ax = axes[r, c]
            ax.imshow(frames[name][k], interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(f"frame {labels[k] if labels is not None else k}", fontsize=8)
            if c == 0:
                ax.set_ylabel(name, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save_png(fig, path)


def decode_episode_frames(dataset_root: Path, export, episode: int = 0,
                          max_frames: int = 8) -> tuple[dict[str, np.ndarray], list[int]]:
    """Evenly spaced frames of ``episode`` decoded from the dataset videos: (camera -> uint8
    [K, H, W, 3], the K frame indices within the episode)."""
    from airvla_synth.export.lerobot import open_dataset
    from airvla_synth.export.schema import CAMERAS, DatasetKeys

    ds = open_dataset(dataset_root, decode_backend=export.decode_backend, episodes=[episode])
    keys = DatasetKeys.from_config(export)
    n = len(ds)
    idx = np.unique(np.linspace(0, n - 1, min(n, max_frames)).round().astype(int))
    out: dict[str, list] = {c: [] for c in CAMERAS}
    for i in idx:
        item = ds[int(i)]
        for c in CAMERAS:
            chw = item[keys.images[c]].numpy()
            out[c].append(np.clip(np.rint(np.transpose(chw, (1, 2, 0)) * 255), 0, 255).astype(np.uint8))
    return {c: np.stack(v) for c, v in out.items()}, [int(i) for i in idx]


def _trajectory_tracks(config, batch):
    from airvla_synth.randomize.plots import Track
    from airvla_synth.stages.flown import read_trajectory

    tracks, draws = [], []
    for k in sorted(batch.outcomes):
        traj = read_trajectory(config, k)
        if traj is None:
            continue
        d = traj.synthesis.get("draws") or {}
        if traj.x is not None:
            tracks.append(Track(positions=np.asarray(traj.x)[:, :3], kind=str(d.get("kind", "nominal")),
                                accepted=traj.status == "accepted"))
        if d:
            draws.append(d)
    return tracks, draws


def _compositing_preview(config, batch, splat: Path, library_dir: Path, film: dict, film_idx: list[int],
                         out: Path) -> Path | None:
    """Re-render the first episode's downward view at the filmstrip's frames, before / after compositing."""
    from airvla_synth import episode as ep
    from airvla_synth.compositing.composite import composite_episode
    from airvla_synth.compositing.library import load_library
    from airvla_synth.compositing.preview import write_compositing_preview
    from airvla_synth.render.api import render_batch
    from airvla_synth.scene.cameras import CameraRig
    from airvla_synth.scene.spec import load_scene
    from airvla_synth.splats.ply import load_ply
    from airvla_synth.stages.flown import read_trajectory

    traj = read_trajectory(config, batch.chosen[0])
    if traj is None or traj.x is None:
        return None
    frames = ep.sample_frames(traj.t, traj.x, traj.gripper_aperture, traj.gripper_command, config.fps)
    idx = np.asarray(film_idx, dtype=int)
    spec = load_scene(config.scene_dir)
    rig = CameraRig.from_spec(spec.cameras)
    cams = [rig.camera("downward", frames.T_WB[i], config.resolution) for i in idx]
    raw = np.stack([r.rgb for r in render_batch(load_ply(splat), cams, backend=config.render.backend,
                                                 background=tuple(config.render.background))])
    after = composite_episode(raw, frames.aperture[idx], load_library(library_dir), config.compositing.feather_px,
                              mode=config.compositing.lookup)
    return write_compositing_preview(out, raw, after, external=film["external"], apertures=frames.aperture[idx],
                                     max_frames=len(idx),
                                     title=f"episode 0 (attempt {batch.chosen[0]}), frames {list(map(int, idx))}")


def write_report(config, result, batch, splat: Path, library_dir: Path) -> Path:
    """Write ``<work>/report.json`` and the PNGs under ``<work>/report/``; returns report.json's path."""
    from airvla_synth.randomize.plots import plot_draws, plot_trajectories
    from airvla_synth.scene.spec import load_scene

    start = time.perf_counter()
    work = config.work_path
    png_dir = work / "report"
    png_dir.mkdir(parents=True, exist_ok=True)
    spec = load_scene(config.scene_dir)
    pngs: dict[str, str] = {}
    problems: dict[str, str] = {}

    def attempt(name: str, fn) -> None:
        try:
            path = fn()
            if path is not None:
                pngs[name] = str(Path(path))
        except Exception as exc:  # noqa: BLE001 - a picture that fails must not sink the run
            problems[name] = f"{type(exc).__name__}: {exc}"

    tracks, draws = _trajectory_tracks(config, batch)
    attempt("trajectories", lambda: plot_trajectories(spec, tracks, png_dir / "trajectories.png",
                                                      title=f"{config.scene}: {len(batch.chosen)} episodes"))
    if draws:
        attempt("draws", lambda: plot_draws(draws, png_dir / "draws.png", title=f"{config.scene}: draws"))
    film: dict = {}
    film_idx: list[int] = []
    if batch.chosen:
        def filmstrip():
            images, idx = decode_episode_frames(result.dataset, config.export, 0)
            film.update(images)
            film_idx.extend(idx)
            return plot_filmstrip(film, png_dir / "filmstrip.png", title=f"{config.scene}: episode 0 (decoded)",
                                  labels=idx)

        attempt("filmstrip", filmstrip)
        if film:
            attempt("compositing", lambda: _compositing_preview(config, batch, splat, library_dir, film, film_idx,
                                                                png_dir / "compositing.png"))
    steps = episode_step_seconds(batch)
    stage_seconds = dict(result.stage_seconds)
    stage_seconds["report"] = time.perf_counter() - start
    attempt("timing", lambda: plot_timing(stage_seconds, steps, png_dir / "timing.png"))
    stage_seconds["report"] = time.perf_counter() - start

    flown = len(batch.outcomes)
    accepted = sum(o.status == "accepted" for o in batch.outcomes.values())
    wall = sum(stage_seconds.values())
    report = {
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
        "episode_attempts": batch.chosen,
        "attempts_flown": flown,
        "attempts_accepted": accepted,
        "acceptance_rate": accepted / flown if flown else None,
        "rejected": batch.rejected_reasons,
        "executor": batch.executor,
        "workers": batch.workers,
        "stage_seconds": stage_seconds,
        "skipped_stages": result.skipped,
        "episode_step_seconds": steps,
        "episodes_per_hour": (3600.0 * batch.newly_accepted / stage_seconds["episodes"]
                              if batch.newly_accepted and stage_seconds.get("episodes") else None),
        "wall_seconds": wall,
        "pngs": pngs,
        "png_errors": problems,
    }
    path = work / "report.json"
    atomic_write_json(path, report)
    result.stage_seconds.update(stage_seconds)
    return path


def read_report(work: str | Path) -> dict:
    return json.loads((Path(work) / "report.json").read_text())
