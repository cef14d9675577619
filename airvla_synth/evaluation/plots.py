"""Pictures of an evaluation: the flown paths over the scene coloured by outcome (PNG), episode videos (MP4).

`plot_paths` draws the scene (`randomize.plots.draw_scene`, top and side views) with every episode's flown
path: successes green, collisions red (a cross where they ended), other failures (timeout, divergence,
gate missed) orange, each starting at a dot. An episode flown with a gate placement of its own
(``randomize.gate_pose``: the record's ``gate_pose``) gets that gate drawn as an outline in its outcome's
colour, and the scene's gate is then drawn faint. `VideoWriter` encodes RGB frames (uint8 [H, W, 3]) to an H.264
MP4 with PyAV.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from airvla_synth.figures import save_figure, subplots
from airvla_synth.randomize.plans import placed_scene
from airvla_synth.scene.drawing import draw_gate, draw_scene
from airvla_synth.scene.spec import SceneSpec

OUTCOME_COLORS = {"success": "tab:green", "collision": "tab:red", "failure": "tab:orange"}


def outcome(record: dict) -> str:
    """"success", "collision" or "failure" of an ``eval.json`` episode record."""
    if record["success"]:
        return "success"
    return "collision" if record["collision"] else "failure"


def plot_paths(spec: SceneSpec, records: list[dict], paths: list[np.ndarray], path: str | Path,
               title: str = "") -> Path:
    """Top (x-y) and side (x-z) views of ``spec`` with the flown ``paths`` ([n, 3] world m, one per record) and
    each record's own gate where it has a ``gate_pose``."""
    from matplotlib.lines import Line2D  # lazy: matplotlib is slow to import and only pictures need it

    lo, hi = np.asarray(spec.room.min), np.asarray(spec.room.max)
    ratio_top = (hi[1] - lo[1]) / (hi[0] - lo[0])
    ratio_side = (hi[2] - lo[2]) / (hi[0] - lo[0])
    fig, axes = subplots(2, 1, figsize=(8, 8 * (ratio_top + ratio_side) + 1.2),
                         gridspec_kw={"height_ratios": [ratio_top, ratio_side]})
    order = sorted(range(len(records)), key=lambda i: outcome(records[i]) == "success")  # failures on top
    gates = [None if r.get("gate_pose") is None else placed_scene(spec, r["gate_pose"]).gate for r in records]
    placed = any(g is not None for g in gates)
    for ax, view, name in ((axes[0], (0, 1), "top view"), (axes[1], (0, 2), "side view")):
        draw_scene(ax, spec, view, gate_alpha=0.2 if placed else None)
        for i in reversed(order):
            p, kind = np.asarray(paths[i]), outcome(records[i])
            color = OUTCOME_COLORS[kind]
            if gates[i] is not None:
                draw_gate(ax, spec, gates[i], view, color)
            ax.plot(p[:, view[0]], p[:, view[1]], color=color, lw=1.0, alpha=0.85)
            ax.plot(p[0, view[0]], p[0, view[1]], "o", color=color, ms=3)
            if kind != "success":
                ax.plot(p[-1, view[0]], p[-1, view[1]], "x", color=color, ms=5)
        ax.set_title(name)
    counts = {k: sum(outcome(r) == k for r in records) for k in OUTCOME_COLORS}
    handles = [Line2D([], [], color=c, label=f"{k} ({counts[k]})") for k, c in OUTCOME_COLORS.items()]
    axes[0].legend(handles=handles, loc="upper left", fontsize=8, framealpha=0.8)
    fig.suptitle(title or f"{spec.name}: evaluation")
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


class VideoWriter:
    """An H.264 MP4 at ``path`` of RGB frames at ``fps`` (odd sizes are padded by one pixel); use as a
    context manager, `add` each frame."""

    def __init__(self, path: str | Path, fps: int, crf: int = 23):
        self.path = Path(path)
        self.fps = int(fps)
        self.crf = int(crf)
        self._container = None
        self._stream = None
        self.frames = 0

    def __enter__(self) -> VideoWriter:
        return self

    def add(self, frame: np.ndarray) -> None:
        import av  # lazy: PyAV loads FFmpeg; only video code needs it

        frame = np.asarray(frame, dtype=np.uint8)
        h, w = frame.shape[:2]
        frame = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
        if self._container is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._container = av.open(str(self.path), mode="w")
            self._stream = self._container.add_stream("libx264", rate=self.fps)
            self._stream.width, self._stream.height = frame.shape[1], frame.shape[0]
            self._stream.pix_fmt = "yuv420p"
            self._stream.options = {"crf": str(self.crf), "preset": "veryfast"}
        for packet in self._stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        if self._container is not None:
            for packet in self._stream.encode():
                self._container.mux(packet)
            self._container.close()
            self._container = None

    def __exit__(self, *exc) -> None:
        self.close()
