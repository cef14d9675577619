"""Observations through the dataset's video codec (``evaluate.observation_codec: dataset``).

A policy trained on an exported dataset saw its frames after the export's encoder (``export.vcodec``,
``pix_fmt``, ``crf``, ``preset``, ... through LeRobot's ``RGBEncoderConfig``: `export.lerobot.encoder_config`)
and a decoder. `FrameCodec.roundtrip(image)` gives a rendered uint8 [H, W, 3] frame the same treatment: it is
encoded as a one-frame mp4 in memory the way the export writes its videos (`export.video.encode_frames`'s
steps and options, `export.video.VideoSettings`), and decoded back with PyAV (LeRobot's pyav backend). The
result is bit-identical to the export's own one-frame video of that image. In an episode's video the encoder
also sees the neighbouring frames (SVT-AV1 filters a keyframe with the frames after it), so a frame there
differs a little less from its render: on ci_tiny at 64 px the mean absolute error to the render is 4.1-4.3
gray levels round-tripped alone, 3.3-3.9 inside a 10-frame clip. One encoder open, one frame, one decode per
camera per policy call keeps it cheap (about 40-60 ms per 64 px frame on a loaded 2-core machine). The
encoder's thread scheduling is put back after it opens (`export.video.SchedulingKept`).
"""

from __future__ import annotations

import io
from fractions import Fraction

import numpy as np

from airvla_synth.export.lerobot import encoder_config
from airvla_synth.export.video import SchedulingKept, VideoSettings


class FrameCodec:
    """Round-trips frames through ``settings`` (module docstring)."""

    def __init__(self, settings: VideoSettings):
        self.settings = settings

    @staticmethod
    def from_export(export, fps: int) -> FrameCodec:
        """The codec of the export section ``export`` (its LeRobot encoder settings) at ``fps``; one encoder thread
        (a frame is tiny: more threads cost more to start than they save)."""
        return FrameCodec(VideoSettings.from_encoder(encoder_config(export), fps, threads=1))

    def roundtrip(self, image: np.ndarray) -> np.ndarray:
        """``image`` uint8 [H, W, 3] RGB encoded and decoded back (uint8 [H, W, 3])."""
        import av  # lazy: PyAV loads FFmpeg

        image = np.ascontiguousarray(image)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[-1] != 3:
            raise ValueError(f"expected a uint8 [H, W, 3] frame, got {image.dtype} {image.shape}")
        buffer = io.BytesIO()
        time_base = Fraction(1, self.settings.fps)
        scheduling = SchedulingKept()
        try:  # the export's own path (`export.video.encode_frames`), one frame, into memory
            with av.open(buffer, "w", format="mp4") as container:
                stream = container.add_stream(self.settings.vcodec, self.settings.fps,
                                              options=dict(self.settings.options))
                stream.pix_fmt = self.settings.pix_fmt
                stream.height, stream.width = image.shape[:2]
                stream.time_base = time_base
                frame = av.VideoFrame.from_ndarray(image, format="rgb24")
                frame.pts = 0
                frame.time_base = time_base
                container.mux(stream.encode(frame))
                scheduling.restore()
                container.mux(stream.encode())
        finally:
            scheduling.restore()
        buffer.seek(0)
        with av.open(buffer, "r") as container:
            for decoded in container.decode(video=0):
                return decoded.to_ndarray(format="rgb24")
        raise RuntimeError(f"{self.settings.vcodec}: no frame came back from a {image.shape[1]} x {image.shape[0]} "
                           "frame")
