"""Splat training (airvla_synth.reconstruct.train): losses, init, densification, a fit from known cameras,
and the ci_tiny capture -> colmap -> train stage."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from airvla_synth import geometry as geo  # noqa: E402
from airvla_synth.config import load_config  # noqa: E402
from airvla_synth.errors import InputError  # noqa: E402
from airvla_synth.reconstruct import train as tr  # noqa: E402
from airvla_synth.reconstruct.losses import l1_loss, photometric_loss, psnr, ssim  # noqa: E402
from airvla_synth.scene.cameras import Camera  # noqa: E402
from airvla_synth.splats.gaussians import Gaussians  # noqa: E402
from airvla_synth.stages.splat import splat_stage  # noqa: E402


def _train_cfg(*overrides: str):
    return load_config("ci_tiny", list(overrides)).train


# ----------------------------------------------------------------------------- losses
def test_psnr_l1_ssim_known_values():
    a = torch.full((16, 16, 3), 0.5)
    b = a + 0.1
    assert psnr(a, b) == pytest.approx(20.0, abs=1e-4)          # mse 0.01 -> 20 dB
    assert psnr(a, a) == math.inf
    assert float(l1_loss(a, b)) == pytest.approx(0.1, abs=1e-6)
    rng = np.random.default_rng(0)
    x = torch.as_tensor(rng.uniform(0, 1, (24, 24, 3)), dtype=torch.float32)
    assert float(ssim(x, x)) == pytest.approx(1.0, abs=1e-5)
    # constant images: SSIM reduces to the luminance term (2 m1 m2 + C1) / (m1^2 + m2^2 + C1)
    c1 = 0.01**2
    expect = (2 * 0.5 * 0.6 + c1) / (0.25 + 0.36 + c1)
    a64, b64 = torch.full((16, 16, 3), 0.5, dtype=torch.float64), torch.full((16, 16, 3), 0.6, dtype=torch.float64)
    assert float(ssim(a64, b64)) == pytest.approx(expect, abs=1e-9)
    # SSIM drops for noise; the training loss is (1 - l) L1 + l (1 - SSIM)
    y = (x + 0.2 * torch.as_tensor(rng.standard_normal((24, 24, 3)), dtype=torch.float32)).clamp(0, 1)
    s = float(ssim(x, y))
    assert 0.0 < s < 0.9
    assert float(photometric_loss(y, x, 0.2)) == pytest.approx(0.8 * float(l1_loss(y, x)) + 0.2 * (1 - s), abs=1e-6)


# ----------------------------------------------------------------------------- init
def test_init_from_points_scales_and_colours():
    h = 0.05
    grid = np.stack(np.meshgrid(*[np.arange(6) * h] * 3, indexing="ij"), -1).reshape(-1, 3)
    rgb = np.random.default_rng(1).uniform(0, 1, (len(grid), 3)).astype(np.float32)
    g = tr.init_gaussians_from_points(grid, rgb, 0.1, 3)
    # every grid point has at least 3 neighbours at exactly h
    np.testing.assert_allclose(g.scales, h, rtol=1e-5)
    np.testing.assert_allclose(g.colors, rgb, atol=1e-6)
    np.testing.assert_allclose(g.opacities, 0.1, rtol=1e-6)
    np.testing.assert_allclose(g.quats, np.tile([1, 0, 0, 0], (len(grid), 1)))


def test_scene_extent_and_holdout_split():
    cams = [Camera.from_fov(geo.make_transform(np.eye(3), [x, 0, 0]), 60, 8, 8) for x in (-1.0, 0.0, 1.0)]
    assert tr.scene_extent(cams) == pytest.approx(1.1)
    views = [tr.TrainView(str(i), cams[0], None) for i in range(10)]
    train, hold = tr.split_holdout(views, 4)
    assert [v.name for v in hold] == ["0", "4", "8"]
    assert len(train) == 7


def test_load_transforms_views_scales_images_and_intrinsics(tmp_path):
    import cv2

    images = tmp_path / "capture" / "images"
    images.mkdir(parents=True)
    img = np.zeros((8, 12, 3), np.uint8)
    img[:, :6] = (200, 100, 40)                                  # RGB; left half
    cv2.imwrite(str(images / "0001.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    cam = Camera(geo.look_at([0, 0, 0], [1, 0, 0]), 10.0, 10.0, 6.0, 4.0, 12, 8)
    colmap = tmp_path / "colmap"
    colmap.mkdir()
    frame = cam.to_nerfstudio_frame("../capture/images/0001.png")
    (colmap / "transforms.json").write_text(json.dumps({"frames": [frame]}))
    (view,) = tr.load_transforms_views(colmap / "transforms.json", [], 0.5)
    assert view.image.shape == (4, 6, 3)
    np.testing.assert_allclose(view.image[:, :3], np.broadcast_to([200 / 255, 100 / 255, 40 / 255], (4, 3, 3)),
                               atol=1e-6)
    assert view.image[:, 3:].max() == 0.0
    assert (view.camera.fx, view.camera.cx, view.camera.cy, view.camera.width) == (5.0, 3.0, 2.0, 6)
    np.testing.assert_allclose(view.camera.T_WC, cam.T_WC, atol=1e-12)
    # the stage on a broken points3D.ply: exit-2 error naming the file, and no <work>/splat left
    (colmap / "points3D.ply").write_bytes(b"not a ply")
    config = load_config("ci_tiny", [f"work_dir={tmp_path}"])
    with pytest.raises(InputError, match="points3D.ply"):
        splat_stage(config)
    assert not (tmp_path / "splat").exists()
    # a frame whose image is missing names the file and the field
    frame["file_path"] = "../capture/images/missing.png"
    (colmap / "transforms.json").write_text(json.dumps({"frames": [frame]}))
    with pytest.raises(InputError, match=r"transforms.json: frames\[0\].file_path"):
        tr.load_transforms_views(colmap / "transforms.json")


# ----------------------------------------------------------------------------- densify / prune / reset
def _params(g: Gaussians, cfg, extent=1.0) -> tr._SplatParams:
    return tr._SplatParams(g, 0, cfg, extent, "cpu")


def test_densify_clones_small_splits_large_prunes_transparent():
    cfg = _train_cfg("train.densify.grad_threshold=0.001", "train.densify.size_threshold=0.05",
                     "train.densify.prune_opacity=0.05", "train.densify.max_gaussians=100")
    n = 10
    scales = np.full((n, 3), 0.01)
    scales[5:] = 0.2                                                        # 5..9 large
    opac = np.full(n, 0.5)
    opac[9] = 0.01                                                          # 9 transparent (and low grad)
    means = np.arange(n * 3, dtype=float).reshape(n, 3)
    g = Gaussians.from_colors(means, np.tile([1, 0, 0, 0], (n, 1)), scales, opac, np.full((n, 3), 0.5))
    sp = _params(g, cfg)
    # give Adam state so that its bookkeeping is exercised
    sp.p["means"].grad = torch.ones_like(sp.p["means"])
    for name in ("scales", "quats", "opacities", "sh_dc", "sh_rest"):
        sp.p[name].grad = torch.zeros_like(sp.p[name])
    sp.opt.step()
    grad2d = torch.tensor([1e-2, 1e-2, 0, 0, 0, 1e-2, 1e-2, 1e-2, 0, 0])  # clone 0, 1; split 5, 6, 7
    stats = tr.DensifyStats()
    tr._densify_and_prune(sp, grad2d, cfg, 1.0, False, torch.Generator().manual_seed(0), stats, 100)
    assert (stats.cloned, stats.split, stats.pruned) == (2, 3, 1)
    assert len(sp) == n + 2 + 3 - 1                                          # +clones, +1 net per split, -pruned
    s = torch.exp(sp.p["scales"]).detach().numpy()
    assert np.sum(np.isclose(s[:, 0], 0.2 / 1.6)) == 6                        # two children for each split
    assert np.sum(np.isclose(s[:, 0], 0.2)) == 1                              # only 8 stays large (9 pruned)
    assert np.sum(np.isclose(s[:, 0], 0.01)) == 7                             # 0..4 and the two clones
    for group in sp.opt.param_groups:                                        # Adam moments follow the edit
        p = group["params"][0]
        assert sp.opt.state[p]["exp_avg"].shape == p.shape
    # children are drawn from the parent: within a few sigma of the parent mean
    kids = sp.p["means"].detach().numpy()[np.isclose(s[:, 0], 0.2 / 1.6)]
    parents = means[[5, 6, 7]]
    d = np.min(np.linalg.norm(kids[:, None] - parents[None], axis=-1), axis=1)
    assert np.all(d < 5 * 0.2 * np.sqrt(3))


def test_densify_respects_max_gaussians_and_opacity_reset():
    cfg = _train_cfg("train.densify.grad_threshold=0.001", "train.densify.max_gaussians=12")
    n = 10
    g = Gaussians.from_colors(np.random.default_rng(0).normal(size=(n, 3)), np.tile([1, 0, 0, 0], (n, 1)),
                              np.full((n, 3), 0.001), np.full(n, 0.9), np.full((n, 3), 0.5))
    sp = _params(g, cfg)
    grad2d = torch.linspace(0.01, 0.1, n)
    stats = tr.DensifyStats()
    tr._densify_and_prune(sp, grad2d, cfg, 1.0, False, torch.Generator().manual_seed(0), stats, 100)
    assert len(sp) == 12 and stats.cloned == 2
    # the two strongest gradients were cloned
    m = sp.p["means"].detach().numpy()
    np.testing.assert_allclose(np.sort(m[10:], axis=0), np.sort(g.means[[8, 9]], axis=0))
    sp.reset_opacity(0.01)
    assert float(torch.sigmoid(sp.p["opacities"].detach()).max()) == pytest.approx(0.01, rel=1e-4)


# ----------------------------------------------------------------------------- fitting from known cameras
def _ring_cameras(n: int, size: int) -> list[Camera]:
    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n
        eye = np.array([1.6 * np.cos(a), 1.6 * np.sin(a), 0.4 * np.sin(2 * a)])
        cams.append(Camera.from_fov(geo.look_at(eye, [0, 0, 0]), 60, size, size))
    return cams


def test_training_from_a_perturbed_init_raises_holdout_psnr(tmp_path):
    rng = np.random.default_rng(3)
    n = 200
    means = rng.uniform(-0.5, 0.5, (n, 3))
    truth = Gaussians.from_colors(means, geo.quat_normalize(rng.normal(size=(n, 4))), rng.uniform(0.04, 0.09, (n, 3)),
                                  rng.uniform(0.6, 0.95, n), rng.uniform(0.05, 0.95, (n, 3)))
    cams = _ring_cameras(12, 32)
    images = tr.render_training_views(truth, cams, [0.0, 0.0, 0.0])
    views = [tr.TrainView(f"{k:02d}", c, im) for k, (c, im) in enumerate(zip(cams, images, strict=True))]
    train_views, hold = tr.split_holdout(views, 4)
    # init: positions off by ~3 cm, grey, the 3DGS scale/opacity rule
    init = tr.init_gaussians_from_points(means + rng.normal(0, 0.03, means.shape), np.full((n, 3), 0.5), 0.1, 3)
    cfg = _train_cfg("train.iterations=200", "train.init_opacity=0.1", "train.densify.start=50",
                     "train.densify.stop=160", "train.densify.every=50")
    before = tr.evaluate(init, hold, [0, 0, 0])["psnr"]
    result = tr.train_gaussians(init, train_views, cfg, seed=0, progress=False)
    after = tr.evaluate(result.gaussians, hold, [0, 0, 0])
    fit = tr.evaluate(result.gaussians, train_views, [0, 0, 0])["psnr"]
    # the exported standard PLY reads back to the same splat
    from airvla_synth.splats.ply import load_ply, save_ply

    back = load_ply(save_ply(result.gaussians, tmp_path / "fit.ply"))
    for name in ("means", "scales", "opacities", "sh"):
        np.testing.assert_allclose(getattr(back, name), getattr(result.gaussians, name), rtol=1e-5, atol=1e-6)
    assert np.allclose(np.abs(np.sum(back.quats * result.gaussians.quats, axis=1)), 1.0, atol=1e-5)
    assert after["psnr"] > before + 4.5, (before, after["psnr"])         # ~18 -> ~23.5 dB
    assert fit > before + 7.0, (before, fit)                                # ~18 -> ~26 dB on the fitted views
    assert np.mean(result.losses[-10:]) < 0.6 * np.mean(result.losses[:10])
    # densification ran twice (iterations 100 and 150) and grew the splat
    assert [h["iteration"] for h in result.densify.history] == [100, 150]
    assert len(result.gaussians) == n + result.densify.cloned + result.densify.split - result.densify.pruned > n


def test_sh_degree_ramp_and_random_background():
    rng = np.random.default_rng(5)
    n = 60
    means = rng.uniform(-0.4, 0.4, (n, 3))
    truth = Gaussians.from_colors(means, np.tile([1, 0, 0, 0], (n, 1)), np.full((n, 3), 0.06), np.full(n, 0.9),
                                  rng.uniform(0.1, 0.9, (n, 3)))
    cams = _ring_cameras(6, 24)
    views = [tr.TrainView(str(k), c, im) for k, (c, im) in
             enumerate(zip(cams, tr.render_training_views(truth, cams, [0, 0, 0]), strict=True))]
    cfg = _train_cfg("train.iterations=25", "train.sh_degree=2", "train.sh_increase_every=10",
                     "train.background=random", "train.lr.sh_rest=0.01", "train.densify.start=100")
    result = tr.train_gaussians(truth, views, cfg, seed=1, progress=False)
    # degree 0 for iterations 1-10, 1 for 11-20, 2 from 21: the export carries 9 coefficients
    assert result.sh_degree == 2 and result.gaussians.sh.shape == (n, 9, 3)
    assert np.abs(result.gaussians.sh[:, 1:4]).max() > 1e-3                  # degree-1 terms were trained
    assert np.all(np.isfinite(result.losses)) and not result.densify.history


def test_gsplat_backend_without_cuda_is_an_input_error():
    if torch.cuda.is_available():
        pytest.skip("CUDA present")
    with pytest.raises(InputError, match="train.backend"):
        tr.training_backend("gsplat")
    assert tr.training_backend("auto") == ("torch", "cpu")


# ----------------------------------------------------------------------------- the stage on ci_tiny
def test_train_stage_missing_colmap_is_exit_2(run_cli, tmp_path, capsys):
    rc = run_cli("train", "--config", "ci_tiny", f"work_dir={tmp_path}")
    assert rc == 2
    assert "transforms.json" in capsys.readouterr().err


CI_TINY_MIN_HOLDOUT_PSNR_DB = 20.0
"""Floor of the ci_tiny splat's held-out PSNR. Its training is chaotic (another CPU's 1-LSB rounding trains
another splat), so it is checked for quality, not compared with a recording: 25.7-26.0 dB on an AMD EPYC host
and 25.8-26.1 dB under ``NUMBA_CPU_NAME=generic ATEN_CPU_CAPABILITY=default`` (seeds 0-1; the ``look_at:
objects`` capture, 1000 iterations at 96 x 72); the floor leaves 5 dB to another CPU's splat."""


def test_ci_tiny_trained_splat(ci_tiny_splat, run_cli, capsys):
    from airvla_synth.splats.ply import load_ply

    splat_dir = ci_tiny_splat / "splat"
    report = json.loads((splat_dir / "train_report.json").read_text())
    assert report["holdout_views"] >= 4 and report["resolution"] == [96, 72]
    assert report["holdout_psnr"] >= CI_TINY_MIN_HOLDOUT_PSNR_DB, report["holdout_psnr"]
    g = load_ply(splat_dir / "splat.ply")
    assert len(g) == report["gaussians"]
    assert np.all(np.isfinite(g.means)) and np.all((g.opacities > 0) & (g.opacities < 1))
    assert (splat_dir / "holdout.png").stat().st_size > 1000
    # unchanged inputs: the stage is skipped and says so
    mtime = (splat_dir / "splat.ply").stat().st_mtime_ns
    capsys.readouterr()
    assert run_cli("train", "--config", "ci_tiny", f"work_dir={ci_tiny_splat}") == 0
    out = capsys.readouterr().out
    assert "held-out PSNR" in out and "skipped" in out
    assert (splat_dir / "splat.ply").stat().st_mtime_ns == mtime


def test_config_rejects_bad_train_values():
    with pytest.raises(InputError, match="train.densify.prune_opacity"):
        load_config("ci_tiny", ["train.densify.prune_opacity=1.5"])
    with pytest.raises(InputError, match="train.background"):
        load_config("ci_tiny", ["train.background=blue"])
    cfg = load_config()                                                     # the 3DGS defaults
    assert dataclasses.asdict(cfg.train)["lr"]["sh_rest"] == pytest.approx(cfg.train.lr.sh_dc / 20)
