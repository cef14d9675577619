"""An episode's camera frames encoded straight to mp4 with PyAV, the way LeRobot encodes them.

`EpisodeEncoder` encodes one camera's frames (uint8 [F, H, W, 3] RGB) of one episode into one mp4 in
a background thread (PyAV releases the GIL while it converts and encodes), with the codec, pixel
format, GOP, CRF, preset and thread options LeRobot's own encoder uses for the same
``RGBEncoderConfig`` (``get_codec_options``), frame k at pts k in time base 1 / fps. The finished
`EncodedVideo` carries the frame count read from the mp4's index (no decoding) and the camera's
per-channel statistics (`image_stats`), so `airvla_synth.export.lerobot.write_shard` hands LeRobot
finished files and nothing is encoded twice.

The supported codecs (``export.vcodec``): ``libsvtav1`` (AV1, SVT-AV1) and ``h264`` (libx264);
both are decoded by LeRobot's ``pyav`` and ``torchcodec`` backends.

SVT-AV1 run as root (a container's usual user) switches the thread that opens an encoder to real-time
scheduling (``SCHED_FIFO`` at priority 99), and the sixteen or so threads it then starts inherit it. A
real-time thread is never time-sliced with ordinary ones: the encoders would run ahead of the renderer
and every other process on the machine, and a process forked from such a thread (a worker pool started
after a main thread encoded) would run all its threads real-time. `SchedulingKept` puts every thread the
opening made real-time back to the scheduling the opening thread had; `encode_frames` uses it.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

STATS_QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
"""The quantiles of LeRobot's stats (``compute_stats.DEFAULT_QUANTILES``), keys ``q01`` .. ``q99``."""


@dataclass(frozen=True)
class VideoSettings:
    """What an mp4 is encoded with: PyAV encoder name, pixel format, fps and the codec options
    (strings, as LeRobot's ``VideoEncoderConfig.get_codec_options(threads, as_strings=True)`` makes them)."""

    vcodec: str
    pix_fmt: str
    fps: int
    options: dict[str, str]

    @staticmethod
    def from_encoder(encoder, fps: int, threads: int | None = None) -> VideoSettings:
        """A LeRobot ``RGBEncoderConfig``'s settings at ``fps`` with ``threads`` encoder threads (None: the codec's)."""
        return VideoSettings(encoder.vcodec, encoder.pix_fmt, fps, encoder.get_codec_options(threads, as_strings=True))


@dataclass(frozen=True)
class EncodedVideo:
    """A finished mp4: its path, the frames its index holds, and per-channel stats of its source frames."""

    path: Path
    frames: int
    stats: dict[str, np.ndarray]
    """`image_stats` of the source frames (0..255 scale, per channel)."""


_REAL_TIME = tuple(getattr(os, name) for name in ("SCHED_FIFO", "SCHED_RR") if hasattr(os, name))
"""The real-time scheduling policies (Linux)."""


def thread_scheduling() -> dict[int, tuple[int, int]]:
    """This process's threads: native thread id -> (scheduling policy, static priority); {} where the OS
    does not list them (not Linux)."""
    if not hasattr(os, "sched_getscheduler") or not os.path.isdir("/proc/self/task"):
        return {}
    out = {}
    for name in os.listdir("/proc/self/task"):
        tid = int(name)
        try:
            out[tid] = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
        except OSError:   # the thread ended meanwhile
            pass
    return out


class SchedulingKept:
    """Undoes what opening a video encoder did to thread scheduling (see the module docstring).

    Made on the thread that will open the encoder, before it does; `restore` (after the encoder opened,
    i.e. after its first ``encode``, and again when it is done) gives every thread of the process that is
    now real-time but was not, or was at another priority, the scheduling it had before, and threads
    started since then the opening thread's. A thread real-time by the user's choice (``chrt``) is kept.
    """

    def __init__(self) -> None:
        self.before = thread_scheduling()
        self.opener = self.before.get(threading.get_native_id())

    def restore(self) -> None:
        """Put the changed threads back."""
        for tid, now in thread_scheduling().items():
            was = self.before.get(tid, self.opener)
            if now[0] not in _REAL_TIME or was is None or now == was:
                continue
            try:
                os.sched_setscheduler(tid, was[0], os.sched_param(was[1]))
            except (ProcessLookupError, PermissionError):   # ended meanwhile / not ours to change
                pass


def encode_frames(frames: np.ndarray, path: str | Path, settings: VideoSettings) -> None:
    """Encode uint8 [F, H, W, 3] RGB ``frames`` into a new mp4 at ``path`` (frame k at pts k / fps)."""
    import av.logging  # lazy: PyAV loads FFmpeg; only video code needs it (binds av too)

    frames = np.asarray(frames)
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3 or len(frames) == 0:
        raise ValueError(f"expected uint8 [F, H, W, 3] frames, got {frames.dtype} {frames.shape}")
    time_base = Fraction(1, settings.fps)
    av.logging.set_libav_level(av.logging.WARNING)   # LeRobot's encoder level: x264 prints its settings at INFO
    scheduling = SchedulingKept()
    try:
        with av.open(str(path), "w") as container:
            stream = container.add_stream(settings.vcodec, settings.fps, options=dict(settings.options))
            stream.pix_fmt = settings.pix_fmt
            stream.height, stream.width = frames.shape[1:3]
            stream.time_base = time_base
            for k, image in enumerate(frames):
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
                frame.pts = k
                frame.time_base = time_base
                container.mux(stream.encode(frame))
                if k == 0:   # the encoder opened with the first frame
                    scheduling.restore()
            container.mux(stream.encode())
    finally:
        scheduling.restore()


def mp4_frame_count(path: str | Path) -> int:
    """Frames in an mp4's first video stream, from its index (sample table), without decoding."""
    import av  # lazy: PyAV loads FFmpeg; only video code needs it

    with av.open(str(path)) as container:
        return int(container.streams.video[0].frames)


def stats_sample(num_frames: int) -> np.ndarray:
    """The frame indices whose pixels make a camera's stats: evenly spaced, as many as LeRobot's
    ``compute_stats.sample_indices`` samples from an episode (all frames up to 100, then F^0.75)."""
    count = num_frames if num_frames < 100 else max(100, min(int(num_frames ** 0.75), 10_000))
    return np.round(np.linspace(0, num_frames - 1, count)).astype(int)


def image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """Per-channel statistics of uint8 [F, H, W, C] frames over the `stats_sample` frames, exact from their
    256-bin histograms: min, max, mean, std, count ([1]: the frames sampled, as LeRobot counts them) and
    the quantiles q01 .. q99 (the smallest value whose cumulative share reaches q), each [C] in 0..255."""
    sample = frames[stats_sample(len(frames))]
    hist = np.stack([np.bincount(sample[..., c].ravel(), minlength=256) for c in range(sample.shape[-1])])
    values = np.arange(256, dtype=np.float64)
    total = hist.sum(axis=1)
    mean = hist @ values / total
    var = hist @ values ** 2 / total - mean ** 2
    present = hist > 0
    cdf = np.cumsum(hist, axis=1) / total[:, None]
    stats = {
        "min": np.argmax(present, axis=1).astype(np.float64),
        "max": (255 - np.argmax(present[:, ::-1], axis=1)).astype(np.float64),
        "mean": mean,
        "std": np.sqrt(np.maximum(var, 0.0)),
        "count": np.array([len(sample)]),
    }
    for q in STATS_QUANTILES:
        stats[f"q{round(q * 100):02d}"] = np.array([np.searchsorted(row, q - 1e-12) for row in cdf], np.float64)
    return stats


class EpisodeEncoder:
    """Encodes one camera's frames of one episode to ``path`` in a background thread.

    ``EpisodeEncoder(frames, path, settings)`` starts at once; `result` waits and returns the
    `EncodedVideo` (its frame count read back from the mp4 index), re-raising an encoder error.
    """

    def __init__(self, frames: np.ndarray, path: str | Path, settings: VideoSettings):
        self.path = Path(path)
        self._frames = frames
        self._settings = settings
        self._error: BaseException | None = None
        self._stats: dict[str, np.ndarray] = {}
        self._thread = threading.Thread(target=self._run, name=f"encode:{self.path.name}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            encode_frames(self._frames, self.path, self._settings)
            self._stats = image_stats(self._frames)
        except BaseException as exc:  # handed to the caller by result()
            self._error = exc

    @property
    def frames(self) -> np.ndarray:
        """The frames it encodes (the array it was given)."""
        return self._frames

    def wait(self) -> None:
        """Wait until the encoder has stopped (finished or failed)."""
        self._thread.join()

    def result(self) -> EncodedVideo:
        """Wait for the encoder; the finished video."""
        self.wait()
        if self._error is not None:
            raise RuntimeError(f"encoding {self.path} failed: {self._error}") from self._error
        return EncodedVideo(self.path, mp4_frame_count(self.path), self._stats)
