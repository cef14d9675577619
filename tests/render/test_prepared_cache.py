"""The cpu backend keeps a splat's prepared data between `render` calls on the same unchanged
`Gaussians` (`render_cache.PreparedCache`): prepared once, a changed array noticed, memory bounded,
one kept `Prepared` per caller at a time; and the backend registry is the one list of backends."""

from __future__ import annotations

import gc
import threading
import typing

import numpy as np
import pytest

from airvla_synth import geometry as geo
from airvla_synth.render import cache as render_cache
from airvla_synth.render.api import BACKEND_NAMES, BACKENDS, prepared_cache, render
from airvla_synth.render.config import RenderConfig
from airvla_synth.scene.cameras import Camera
from airvla_synth.splats.gaussians import Gaussians


def _splat(n: int = 400, seed: int = 0) -> Gaussians:
    rng = np.random.default_rng(seed)
    means = rng.uniform(-1.0, 1.0, (n, 3)) + np.array([0.0, 0.0, 4.0])
    quats = rng.normal(size=(n, 4))
    return Gaussians.from_colors(means, quats / np.linalg.norm(quats, axis=1, keepdims=True),
                                 rng.uniform(0.03, 0.12, (n, 3)), rng.uniform(0.3, 0.95, n), rng.uniform(0, 1, (n, 3)))


CAM = Camera.from_fov(geo.look_at(np.zeros(3), np.array([0.0, 0.0, 4.0])), 60.0, 48, 40)


def _fresh(g: Gaussians) -> np.ndarray:
    """``g`` rendered from a copy (a new object: never a kept entry)."""
    copy = Gaussians(g.means.copy(), g.quats.copy(), g.scales.copy(), g.opacities.copy(), g.sh.copy())
    return render(copy, CAM, backend="cpu").rgb


def test_a_loop_of_renders_prepares_the_splat_once():
    cache = prepared_cache()
    g = _splat()
    before = cache.prepares
    first = render(g, CAM, backend="cpu").rgb
    for _ in range(4):
        np.testing.assert_array_equal(render(g, CAM, backend="cpu").rgb, first)
    assert cache.prepares - before == 1


@pytest.mark.parametrize("edit", ["means", "opacities", "sh", "scales", "quats", "one value", "replaced"])
def test_a_changed_array_is_noticed_by_the_next_render(edit):
    g = _splat()
    before = render(g, CAM, backend="cpu").rgb
    if edit == "means":
        g.means += np.float32(0.15)                    # in place: same array object
    elif edit == "opacities":                          # raised: the kept boxes (from the old opacities) would cut
        g.opacities[:] = np.minimum(g.opacities * np.float32(3.0), np.float32(0.99))
    elif edit == "sh":
        g.sh[:, 0, 0] += np.float32(1.0)
    elif edit == "scales":
        g.scales[:] = g.scales * np.float32(1.5)
    elif edit == "quats":
        g.quats[:, [1, 2]] = g.quats[:, [2, 1]]
    elif edit == "one value":                          # a single Gaussian, the nearest to the view's centre, moved
        k = int(np.argmin(np.linalg.norm(g.means[:, :2], axis=1) + g.means[:, 2]))
        g.means[k, 0] += np.float32(0.2)
    else:
        g.means = g.means + np.float32(0.15)           # a new array
    after = render(g, CAM, backend="cpu").rgb
    assert np.abs(after - before).max() > 1e-3         # the edit shows
    np.testing.assert_array_equal(after, _fresh(g))    # and the image is that of the edited splat


def test_memory_is_bounded_and_dead_splats_are_dropped():
    cache = prepared_cache()
    splats = [_splat(seed=k) for k in range(render_cache.PREPARED_KEPT + 3)]
    for g in splats:
        render(g, CAM, backend="cpu")
    assert len(cache) <= render_cache.PREPARED_KEPT
    cache.clear()
    g = _splat(seed=99)
    render(g, CAM, backend="cpu")
    assert len(cache) == 1
    del g
    gc.collect()
    assert len(cache) == 0                              # the cache holds no splat alive


def test_threads_rendering_one_splat_get_correct_images():
    g = _splat(n=3000)
    cams = [Camera.from_fov(geo.look_at(np.array([0.3 * k, 0.0, 0.0]), np.array([0.0, 0.0, 4.0])), 60.0, 64, 48)
            for k in range(4)]
    want = [_fresh_at(g, c) for c in cams]
    got: dict[tuple[int, int], np.ndarray] = {}
    errors: list[BaseException] = []

    def work(worker: int) -> None:
        try:
            for rep in range(6):
                k = (worker + rep) % len(cams)
                got[worker, rep] = (k, render(g, cams[k], backend="cpu").rgb)
        except BaseException as exc:   # noqa: BLE001 - reported by the main thread
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(w,)) for w in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert len(got) == 18
    for k, rgb in got.values():
        np.testing.assert_array_equal(rgb, want[k])


def _fresh_at(g: Gaussians, cam: Camera) -> np.ndarray:
    copy = Gaussians(g.means.copy(), g.quats.copy(), g.scales.copy(), g.opacities.copy(), g.sh.copy())
    return render(copy, cam, backend="cpu").rgb


def test_digest_notices_any_single_changed_word():
    rng = np.random.default_rng(3)
    words = rng.integers(0, 2**63, 10_001, dtype=np.uint64)
    base = int(render_cache._digest_words(words))
    for k in (0, 1, 5000, 10_000):
        for bit in (0, 31, 63):
            w = words.copy()
            w[k] ^= np.uint64(1 << bit)
            assert int(render_cache._digest_words(w)) != base
    swapped = words.copy()
    swapped[[10, 11]] = swapped[[11, 10]]               # the same values elsewhere: positions count
    assert int(render_cache._digest_words(swapped)) != base


def test_backend_names_are_one_list():
    assert BACKEND_NAMES == ("auto", *BACKENDS)
    assert typing.get_args(typing.get_type_hints(RenderConfig)["backend"]) == BACKEND_NAMES
