"""Encoding leaves thread scheduling as it found it (`export.video.SchedulingKept`).

SVT-AV1 run as root switches the thread that opens an encoder, and the threads it starts, to
``SCHED_FIFO`` at priority 99. These tests need a machine where root may make threads real-time (the
libraries' own switch then happens too); elsewhere there is nothing to undo and they skip, saying why.
"""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest

from airvla_synth.export.video import VideoSettings, encode_frames, thread_scheduling

AV1 = VideoSettings("libsvtav1", "yuv420p", 15, {"g": "2", "crf": "30", "preset": "12", "svtav1-params": "lp=1"})
FRAMES = np.random.default_rng(0).integers(0, 256, (6, 64, 64, 3), dtype=np.uint8)


def _real_time_allowed() -> bool:
    """Whether this process may make a thread real-time (root with CAP_SYS_NICE, on Linux)."""
    if not hasattr(os, "sched_setscheduler") or os.geteuid() != 0:
        return False
    result = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            result.append(True)
        except PermissionError:
            result.append(False)

    thread = threading.Thread(target=probe)   # a thread of its own: it ends with the probe
    thread.start()
    thread.join()
    return result[0]


pytestmark = pytest.mark.skipif(not _real_time_allowed(),
                                reason="real-time threads are not allowed here (not root, or no CAP_SYS_NICE)")


def _in_thread(fn) -> object:
    out = []
    thread = threading.Thread(target=lambda: out.append(fn()))
    thread.start()
    thread.join()
    return out[0]


@pytest.mark.filterwarnings("ignore:This process .* is multi-threaded:DeprecationWarning")  # the child only asks
def test_av1_encoding_leaves_no_real_time_thread(tmp_path):
    def encode_and_look() -> tuple:
        encode_frames(FRAMES, tmp_path / "a.mp4", AV1)
        return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority

    assert _in_thread(encode_and_look) == (os.SCHED_OTHER, 0)   # an encoder thread, as the write path runs it
    encode_frames(FRAMES, tmp_path / "b.mp4", AV1)              # and the main thread (what a pool forks from)
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    assert set(thread_scheduling().values()) == {(os.SCHED_OTHER, 0)}
    pid = os.fork()
    if pid == 0:
        os._exit(0 if os.sched_getscheduler(0) == os.SCHED_OTHER else 1)
    assert os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]) == 0


def test_a_thread_real_time_by_choice_keeps_its_priority(tmp_path):
    def encode_at_fifo_10() -> tuple:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        encode_frames(FRAMES, tmp_path / "c.mp4", AV1)
        return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority

    assert _in_thread(encode_at_fifo_10) == (os.SCHED_FIFO, 10)   # not SVT-AV1's 99
