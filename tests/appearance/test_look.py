"""Per-episode camera looks (`airvla_synth.appearance.look`)."""

from __future__ import annotations

import dataclasses

import numpy as np

from airvla_synth.appearance.look import Look, draw_look, neutral_look, noise_rng
from airvla_synth.config import load_config
from airvla_synth.scene.cameras import CameraRig
from airvla_synth.scene.spec import load_scene


def cfg(**changes):
    return dataclasses.replace(load_config("ci_tiny").randomize.appearance, enabled=True, **changes)


def test_draws_are_per_episode_and_reproducible():
    a, b, c = draw_look(cfg(), 7, 3), draw_look(cfg(), 7, 3), draw_look(cfg(), 7, 4)
    assert a == b and a != c
    c0 = cfg()
    looks = [draw_look(c0, 1, k) for k in range(200)]
    ev = np.array([x.exposure_ev for x in looks])
    lo, hi = c0.exposure_ev
    assert lo <= ev.min() and ev.max() <= hi and ev.std() > 0.5 * (hi - lo) / np.sqrt(12)
    fixed = draw_look(cfg(exposure_ev=[-1.0, -1.0], white_balance=[0.3, 0.3]), 1, 0)
    assert fixed.exposure_ev == -1.0 and fixed.white_balance == (2 ** 0.3, 1.0, 2 ** -0.3)
    assert all(abs(x.mounts["forward"].hfov_deg) <= c0.hfov_deg for x in looks)
    rec = a.record()
    assert rec["appearance.exposure_ev"] == a.exposure_ev and len(rec["appearance.downward.offset_m"]) == 3


def test_the_sensor_changes_pixels_as_drawn():
    rng = np.random.default_rng(0)
    img = np.full((2, 32, 32, 3), 0.25, np.float32)
    assert np.array_equal(neutral_look().apply(img, rng), np.full(img.shape, 64, np.uint8))  # 0.25 * 255 = 63.75
    bright = Look(1.0, (1.0, 1.0, 1.0), 1.0, 0.0, 0.0, {}).apply(img, rng)
    assert np.all(bright == 128)  # +1 EV doubles
    warm = Look(0.0, (1.5, 1.0, 0.5), 1.0, 0.0, 0.0, {}).apply(img, rng)
    assert warm[0, 0, 0].tolist() == [96, 64, 32]
    gamma = Look(0.0, (1.0, 1.0, 1.0), 0.5, 0.0, 0.0, {}).apply(img, rng)
    assert np.all(gamma == 128)  # 0.25^0.5
    noisy = Look(0.0, (1.0, 1.0, 1.0), 1.0, 0.02, 0.0, {}).apply(img, rng).astype(float) / 255
    assert abs(noisy.std() - 0.02) < 0.002 and abs(noisy.mean() - 0.25) < 0.002
    edge = np.zeros((1, 32, 32, 3), np.float32)
    edge[:, :, 16:] = 1.0
    blurred = Look(0.0, (1.0, 1.0, 1.0), 1.0, 0.0, 1.5, {}).apply(edge, rng)
    assert 40 < blurred[0, 5, 15, 0] < 128 < blurred[0, 5, 16, 0] < 215 and blurred[0, 5, 0, 0] == 0


def test_mount_jitter_moves_each_camera_a_few_mm_and_degrees():
    spec = load_scene("ci_tiny")
    c0 = cfg()
    look = draw_look(c0, 2, 0)
    moved = look.rig_spec(spec)
    before, after = CameraRig.from_spec(spec.cameras), CameraRig.from_spec(moved.cameras)
    for cam in ("forward", "downward"):
        T0, T1 = before.T_BC[cam], after.T_BC[cam]
        shift = np.abs(T1[:3, 3] - T0[:3, 3])
        assert np.all(shift <= 1e-3 * c0.mount_mm + 1e-12) and shift.max() > 0
        angle = np.degrees(np.arccos(np.clip((np.trace(T0[:3, :3].T @ T1[:3, :3]) - 1) / 2, -1, 1)))
        assert 0 < angle <= np.sqrt(3) * c0.mount_deg + 1e-9
        assert getattr(moved.cameras, cam).hfov_deg == getattr(spec.cameras, cam).hfov_deg + look.mounts[cam].hfov_deg
    ext0, ext1 = spec.cameras.external, moved.cameras.external
    assert np.linalg.norm(np.subtract(ext1.position, ext0.position)) <= np.sqrt(3) * 1e-3 * c0.mount_mm + 1e-12


def test_noise_streams_differ_per_camera():
    a = noise_rng(1, 0, "forward").normal(size=4)
    b = noise_rng(1, 0, "downward").normal(size=4)
    assert not np.allclose(a, b) and np.allclose(a, noise_rng(1, 0, "forward").normal(size=4))
