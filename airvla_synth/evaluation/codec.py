"""Observations through the dataset's video codec (``evaluate.observation_codec: dataset``).

A policy trained on an exported dataset saw its frames after the export's encoder (``export.vcodec``,
``pix_fmt``, ``crf``, ``preset``, ... through LeRobot's ``RGBEncoderConfig``: `export.lerobot.encoder_config`)
and a decoder. `FrameCodec.roundtrip(image)` gives a rendered uint8 [H, W, 3] frame the same treatment: it is
encoded with PyAV as a one-frame stream with the export's codec options (`export.video.VideoSettings`) and
decoded back. One frame is one keyframe here (the dataset's later frames are predicted ones of the same
quality setting), which keeps it cheap: one encoder open, one frame, one decode per camera per step. The
encoder's thread scheduling is put back after it opens (`export.video.SchedulingKept`).
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np

from airvla_synth.export.video import SchedulingKept, VideoSettings

DECODERS = {"libsvtav1": "libdav1d", "libaom-av1": "libdav1d", "h264": "h264", "libx264": "h264"}
"""PyAV encoder -> the decoder of its stream (what LeRobot's pyav backend decodes it with)."""


class FrameCodec:
    """Round-trips frames through ``settings`` (module docstring). ``threads``: encoder threads (1: a step's
    frames are tiny; several threads cost more to start than they save)."""

    def __init__(self, settings: VideoSettings):
        self.settings = settings
        self.decoder = DECODERS.get(settings.vcodec, settings.vcodec)

    @staticmethod
    def from_export(export, fps: int) -> FrameCodec:
        """The codec of the export section ``export`` (its LeRobot encoder settings) at ``fps``."""
        from airvla_synth.export.lerobot import encoder_config  # lazy: LeRobot's encoder config is heavy

        return FrameCodec(VideoSettings.from_encoder(encoder_config(export), fps, threads=1))

    def roundtrip(self, image: np.ndarray) -> np.ndarray:
        """``image`` uint8 [H, W, 3] RGB encoded and decoded back (uint8 [H, W, 3])."""
        import av  # lazy: PyAV loads FFmpeg

        image = np.ascontiguousarray(image)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[-1] != 3:
            raise ValueError(f"expected a uint8 [H, W, 3] frame, got {image.dtype} {image.shape}")
        height, width = image.shape[:2]
        scheduling = SchedulingKept()
        try:
            encoder = av.CodecContext.create(self.settings.vcodec, "w")
            encoder.width, encoder.height = width, height
            encoder.pix_fmt = self.settings.pix_fmt
            encoder.time_base = Fraction(1, self.settings.fps)
            encoder.framerate = Fraction(self.settings.fps, 1)
            encoder.options = dict(self.settings.options)
            frame = av.VideoFrame.from_ndarray(image, format="rgb24").reformat(format=self.settings.pix_fmt)
            frame.pts = 0
            packets = list(encoder.encode(frame))
            scheduling.restore()
            packets += list(encoder.encode(None))
        finally:
            scheduling.restore()
        decoder = av.CodecContext.create(self.decoder, "r")
        frames = []
        for packet in packets:
            frames += decoder.decode(packet)
        frames += decoder.decode(None)
        if not frames:
            raise RuntimeError(f"{self.settings.vcodec}: no frame came back from a {width} x {height} frame")
        return frames[0].to_ndarray(format="rgb24")
