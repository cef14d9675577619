"""Renderer tests: every backend against a straightforward per-pixel reference written here,
cpu against torch, torch gradients against finite differences, SH, projection, background."""

from __future__ import annotations

import numpy as np
import pytest

from airvla_synth import geometry as geo
from airvla_synth.render.api import Render, render, render_batch, resolve_backend
from airvla_synth.render.sh import eval_sh
from airvla_synth.scene.cameras import Camera
from airvla_synth.splats.gaussians import Gaussians

# ----------------------------------------------------------------------------- reference


def reference_render(g: Gaussians, cam: Camera, background=(0.0, 0.0, 0.0), sh_degree: int | None = None):
    """Per-pixel 3DGS reference: every Gaussian evaluated at every pixel centre, front to back.

    Independent of the backends: float64, explicit matrices, the 1.3x-FOV clamp written for a
    centred principal point, plain compositing loop. Returns (rgb, depth, alpha, stopped) with
    ``stopped`` the pixels where the early stop at T < 1e-4 happened."""
    H, W = cam.height, cam.width
    T_CW = cam.T_CW
    R, t = T_CW[:3, :3], T_CW[:3, 3]
    pc = g.means.astype(np.float64) @ R.T + t
    cols, rows = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    T = np.ones((H, W))
    rgb = np.zeros((H, W, 3))
    dsum = np.zeros((H, W))
    done = np.zeros((H, W), bool)
    deg = g.sh_degree if sh_degree is None else sh_degree
    dirs = g.means.astype(np.float64) - cam.position
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    colors = np.maximum(eval_sh(g.sh.astype(np.float64), dirs, deg) + 0.5, 0.0)
    lim_x, lim_y = 1.3 * 0.5 * W / cam.fx, 1.3 * 0.5 * H / cam.fy
    for n in np.argsort(pc[:, 2], kind="stable"):
        x, y, z = pc[n]
        if z < 0.01:
            continue
        cx_, cy_ = np.clip(x / z, -lim_x, lim_x), np.clip(y / z, -lim_y, lim_y)
        J = np.array([[cam.fx / z, 0.0, -cam.fx * cx_ / z], [0.0, cam.fy / z, -cam.fy * cy_ / z]])
        Rg = geo.quat_to_rotmat(g.quats[n].astype(np.float64))
        sigma = Rg @ np.diag(g.scales[n].astype(np.float64) ** 2) @ Rg.T
        cov = J @ R @ sigma @ R.T @ J.T + 0.3 * np.eye(2)
        inv = np.linalg.inv(cov)
        dx, dy = cols - (cam.fx * x / z + cam.cx), rows - (cam.fy * y / z + cam.cy)
        q = inv[0, 0] * dx * dx + 2 * inv[0, 1] * dx * dy + inv[1, 1] * dy * dy
        alpha = np.minimum(0.99, g.opacities[n] * np.exp(-0.5 * q))
        active = (alpha >= 1.0 / 255.0) & ~done
        nxt = T * (1.0 - alpha)
        stop = active & (nxt < 1e-4)
        done |= stop
        use = active & ~stop
        w = np.where(use, alpha * T, 0.0)
        rgb += w[..., None] * colors[n]
        dsum += w * z
        T = np.where(use, nxt, T)
    a = 1.0 - T
    rgb = np.clip(rgb + T[..., None] * np.asarray(background, float), 0, 1)
    depth = np.where(a >= 1e-6, dsum / np.where(a >= 1e-6, a, 1.0), 0.0)
    return rgb, depth, a, done


def psnr(a, b) -> float:
    mse = float(np.mean((np.asarray(a, float) - np.asarray(b, float)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(1.0 / mse)


def random_scene(rng, n: int, degree: int = 0, spread: float = 1.2, depth=(1.5, 5.0), opacity=(0.05, 0.95),
                 scale=(0.01, 0.15)) -> Gaussians:
    """Random Gaussians in front of a camera at the origin looking along +z (some off-screen,
    some behind the camera, some anisotropic and rotated)."""
    z = rng.uniform(*depth, n)
    m = np.stack([rng.uniform(-spread, spread, n) * z / 2, rng.uniform(-spread, spread, n) * z / 2, z], axis=1)
    m[: n // 20, 2] = rng.uniform(-1.0, 0.005, n // 20)          # behind / on the near plane
    sh = rng.normal(scale=0.5, size=(n, (degree + 1) ** 2, 3))
    return Gaussians(m, rng.normal(size=(n, 4)), rng.uniform(*scale, (n, 3)), rng.uniform(*opacity, n), sh)


def look_camera(width=48, height=40, hfov=70.0, T_WC=None, **kw) -> Camera:
    return Camera.from_fov(np.eye(4) if T_WC is None else T_WC, hfov, width, height)


# ----------------------------------------------------------------------------- tests


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cpu_matches_reference_on_random_scenes(seed):
    rng = np.random.default_rng(seed)
    g = random_scene(rng, 250, degree=1)
    pose = geo.make_transform(geo.quat_to_rotmat(geo.quat_from_axis_angle([0.3, 1.0, 0.2], 0.1 * seed)),
                              [0.05 * seed, -0.1, 0.0])
    cam = look_camera(T_WC=pose)
    ref_rgb, ref_depth, ref_alpha, _ = reference_render(g, cam)
    r = render(g, cam, backend="cpu")
    assert r.rgb.shape == (40, 48, 3) and r.depth.shape == (40, 48) and r.alpha.shape == (40, 48)
    assert r.rgb.dtype == np.float32
    assert ref_alpha.mean() > 0.3          # the scene covers the image: the comparison means something
    assert psnr(r.rgb, ref_rgb) >= 40.0
    assert np.abs(r.alpha - ref_alpha).max() < 1e-3
    has = ref_alpha > 0.05
    assert np.abs(r.depth - ref_depth)[has].max() < 1e-3


def test_early_stop_matches_reference_on_opaque_scene():
    """Dense opaque scene: most pixels hit T < 1e-4, exercising the early stop."""
    rng = np.random.default_rng(7)
    g = random_scene(rng, 600, degree=0, spread=1.4, opacity=(0.9, 0.999), scale=(0.1, 0.4))
    cam = look_camera(40, 32)
    ref_rgb, ref_depth, ref_alpha, stopped = reference_render(g, cam)
    assert stopped.mean() > 0.5
    for backend in ("cpu", "torch"):
        r = render(g, cam, backend=backend)
        assert psnr(r.rgb, ref_rgb) >= 40.0
        assert np.abs(r.depth - ref_depth).max() < 1e-3
        assert np.abs(r.alpha - ref_alpha).max() < 1e-4


def test_cpu_and_torch_backends_agree():
    rng = np.random.default_rng(3)
    g = random_scene(rng, 300, degree=2)
    cam = look_camera(50, 34, T_WC=geo.make_transform(np.eye(3), [0.1, 0.05, -0.2]))
    a = render(g, cam, backend="cpu", background=(0.1, 0.2, 0.3))
    b = render(g, cam, backend="torch", background=(0.1, 0.2, 0.3))
    assert a.alpha.mean() > 0.3
    assert psnr(a.rgb, b.rgb) >= 40.0
    assert np.abs(a.alpha - b.alpha).max() < 1e-3
    assert np.abs(a.depth - b.depth)[a.alpha > 0.05].max() < 1e-3


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_sh_view_dependence_matches_reference(degree):
    rng = np.random.default_rng(10 + degree)
    g = random_scene(rng, 120, degree=3)
    g.sh[:, 1:] *= 2.0                                           # strong view dependence
    cams = [look_camera(T_WC=geo.make_transform(geo.quat_to_rotmat(geo.quat_from_axis_angle([0, 1, 0], a)),
                                                [x, 0.0, 0.0])) for a, x in [(-0.25, -0.6), (0.25, 0.6)]]
    for cam in cams:
        ref = reference_render(g, cam, sh_degree=degree)[0]
        assert psnr(render(g, cam, backend="cpu", sh_degree=degree).rgb, ref) >= 40.0
        assert psnr(render(g, cam, backend="torch", sh_degree=degree).rgb, ref) >= 40.0
    # the higher bands change the image: lowering the degree is visible
    low = render(g, cams[0], backend="cpu", sh_degree=degree - 1).rgb
    assert psnr(low, render(g, cams[0], backend="cpu", sh_degree=degree).rgb) < 35.0


def test_sh_basis_is_orthonormal():
    """The 3DGS constants give an orthonormal real-SH basis over the unit sphere (up to sign)."""
    n_t, n_p = 90, 180
    theta = (np.arange(n_t) + 0.5) * np.pi / n_t
    phi = (np.arange(n_p) + 0.5) * 2 * np.pi / n_p
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    dirs = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(-1, 3)
    weight = (np.sin(th) * (np.pi / n_t) * (2 * np.pi / n_p)).reshape(-1)
    basis = []
    for k in range(16):
        sh = np.zeros((len(dirs), 16, 3))
        sh[:, k, 0] = 1.0
        basis.append(eval_sh(sh, dirs, 3)[:, 0])
    B = np.stack(basis, 1)
    gram = B.T @ (B * weight[:, None])
    np.testing.assert_allclose(gram, np.eye(16), atol=2e-3)


def test_gaussian_straight_ahead_lands_at_principal_point():
    for cx, cy in [(24.0, 20.0), (20.5, 23.0)]:
        cam = Camera(np.eye(4), 40.0, 40.0, cx, cy, 48, 40)
        g = Gaussians.from_colors([[0.0, 0.0, 2.0]], [[1, 0, 0, 0]], [[0.05, 0.05, 0.05]], [0.9], [[1, 1, 1]])
        for backend in ("cpu", "torch"):
            r = render(g, cam, backend=backend)
            jj, ii = np.meshgrid(np.arange(48) + 0.5, np.arange(40) + 0.5)
            w = r.alpha / r.alpha.sum()
            assert abs((w * jj).sum() - cx) < 0.05 and abs((w * ii).sum() - cy) < 0.05
            var = (40.0 * 0.05 / 2.0) ** 2 + 0.3                   # (f s / z)^2 + low-pass, px^2
            peak = 0.9 * np.exp(-0.5 * ((jj - cx) ** 2 + (ii - cy) ** 2) / var)
            np.testing.assert_allclose(r.alpha, np.where(peak >= 1 / 255, peak, 0), atol=1e-5)
            np.testing.assert_allclose(r.depth[r.alpha > 0.01], 2.0, atol=1e-5)


def test_world_point_lands_where_camera_projects_it():
    rng = np.random.default_rng(5)
    eye, target = np.array([1.0, -2.0, 1.5]), np.array([0.2, 0.3, 1.0])
    cam = Camera.from_fov(geo.look_at(eye, target), 60.0, 64, 48)
    p = target + rng.normal(scale=0.1, size=3)
    g = Gaussians.from_colors([p], [[1, 0, 0, 0]], [[0.02] * 3], [0.8], [[0.5, 0.5, 0.5]])
    (uv,), (z,) = cam.project(p[None])
    r = render(g, cam, backend="cpu")
    jj, ii = np.meshgrid(np.arange(64) + 0.5, np.arange(48) + 0.5)
    w = r.alpha / r.alpha.sum()
    assert abs((w * jj).sum() - uv[0]) < 0.05 and abs((w * ii).sum() - uv[1]) < 0.05
    assert np.abs(r.depth[r.alpha > 0.05] - z).max() < 1e-4


def test_background_compositing_and_empty_image():
    rng = np.random.default_rng(11)
    g = random_scene(rng, 80)
    cam = look_camera()
    bg = np.array([0.2, 0.5, 0.9])
    for backend in ("cpu", "torch"):
        black = render(g, cam, backend=backend)
        blue = render(g, cam, backend=backend, background=bg)
        expect = np.clip(black.rgb + (1 - black.alpha)[..., None] * bg, 0, 1)
        np.testing.assert_allclose(blue.rgb, expect, atol=1e-5)
    # nothing in view: background everywhere, zero alpha and depth
    away = look_camera(T_WC=geo.make_transform(geo.quat_to_rotmat(geo.quat_from_axis_angle([0, 1, 0], np.pi)),
                                               [0, 0, -3.0]))
    for backend in ("cpu", "torch"):
        r = render(g, away, backend=backend, background=bg)
        np.testing.assert_allclose(r.rgb, np.broadcast_to(bg, r.rgb.shape), atol=1e-6)
        assert r.alpha.max() == 0 and r.depth.max() == 0


def test_behind_camera_and_near_plane_culled():
    g = Gaussians.from_colors([[0, 0, -1.0], [0, 0, 0.005]], [[1, 0, 0, 0]] * 2, [[0.5] * 3] * 2, [0.9, 0.9],
                              [[1, 0, 0]] * 2)
    for backend in ("cpu", "torch"):
        assert render(g, look_camera(), backend=backend).alpha.max() == 0


def test_render_batch_equals_single_renders():
    rng = np.random.default_rng(12)
    g = random_scene(rng, 150, degree=1)
    cams = [look_camera(T_WC=geo.make_transform(np.eye(3), [x, 0, 0])) for x in (-0.3, 0.0, 0.3)]
    batch = render_batch(g, cams, backend="cpu")
    assert len(batch) == 3 and all(isinstance(r, Render) for r in batch)
    for cam, r in zip(cams, batch, strict=True):
        single = render(g, cam, backend="cpu")
        np.testing.assert_array_equal(r.rgb, single.rgb)
    assert psnr(batch[0].rgb, batch[2].rgb) < 30.0                # different views differ
    from airvla_synth.render.api import set_threads

    assert set_threads(1) == 1
    one_thread = render(g, cams[0], backend="cpu")
    assert set_threads(0) >= 1
    np.testing.assert_array_equal(one_thread.rgb, batch[0].rgb)     # threads do not change the image


def test_gsplat_without_cuda_is_a_clear_error():
    from airvla_synth.render.api import gsplat_available

    if gsplat_available():
        pytest.skip("gsplat and CUDA are available here")
    with pytest.raises(RuntimeError, match="CUDA"):
        resolve_backend("gsplat")
    assert resolve_backend("auto") == "cpu"
    with pytest.raises(ValueError, match="unknown render backend"):
        resolve_backend("opengl")
    import airvla_synth.render.gsplat_backend  # noqa: F401 - importable without gsplat (imports it lazily)
    from airvla_synth.cli import main

    assert main(["render", "--config", "ci_tiny", "render.backend=gsplat", "work_dir=/nonexistent/never"]) == 2


def test_torch_gradients_match_finite_differences():
    torch = pytest.importorskip("torch")
    from airvla_synth.render.torch_raster import rasterize

    rng = np.random.default_rng(4)
    n = 3
    means = np.array([[0.0, 0.0, 2.0], [0.15, -0.1, 2.5], [-0.2, 0.1, 3.0]]) + rng.normal(scale=0.02, size=(n, 3))
    params = {
        "means": torch.tensor(means),
        "quats": torch.tensor(rng.normal(size=(n, 4))),
        "scales": torch.tensor(rng.uniform(0.08, 0.2, (n, 3))),
        "opacities": torch.tensor(rng.uniform(0.4, 0.8, n)),
        "sh": torch.tensor(rng.normal(scale=0.4, size=(n, 4, 3))),
    }
    cam = Camera.from_fov(np.eye(4), 60.0, 14, 12)
    viewmat, K = torch.tensor(cam.T_CW), torch.tensor(cam.K)
    wr, wd, wa = (torch.tensor(rng.normal(size=s)) for s in [(12, 14, 3), (12, 14), (12, 14)])

    def loss(p):
        rgb, depth, alpha = rasterize(p["means"], p["quats"], p["scales"], p["opacities"], p["sh"], viewmat, K,
                                      14, 12, background=torch.tensor([0.1, 0.2, 0.3], dtype=torch.float64))
        return (rgb * wr).sum() + 0.1 * (depth * wd).sum() + (alpha * wa).sum()

    leaves = {k: v.clone().requires_grad_(True) for k, v in params.items()}
    loss(leaves).backward()
    eps = 1e-6
    for name, value in params.items():
        grad = leaves[name].grad
        assert grad is not None and torch.isfinite(grad).all() and grad.abs().max() > 1e-3, name
        flat = value.reshape(-1)
        for i in rng.choice(flat.numel(), size=min(6, flat.numel()), replace=False):
            plus, minus = {k: v.clone() for k, v in params.items()}, {k: v.clone() for k, v in params.items()}
            plus[name].reshape(-1)[i] += eps
            minus[name].reshape(-1)[i] -= eps
            fd = (loss(plus) - loss(minus)).item() / (2 * eps)
            an = grad.reshape(-1)[i].item()
            assert abs(fd - an) <= 1e-4 + 1e-3 * abs(fd), (name, int(i), fd, an)


def test_write_filmstrip_grid_reads_back(tmp_path):
    import matplotlib.image as mpimg

    from airvla_synth.figures import write_filmstrip

    red, blue = np.zeros((16, 16, 3)), np.zeros((16, 16, 3), np.uint8)
    red[..., 0] = 1.0
    blue[..., 2] = 255
    path = write_filmstrip({"a": [red, red, red], "b": [blue, blue, blue]}, tmp_path / "strip.png", ["0", "1", "2"])
    img = mpimg.imread(path)
    h, w = img.shape[:2]
    assert w > h                                              # 3 columns x 2 rows
    top, bottom = img[: h // 2, ..., :3].reshape(-1, 3), img[h // 2:, ..., :3].reshape(-1, 3)
    assert ((top[:, 0] > 0.9) & (top[:, 2] < 0.1)).mean() > 0.1       # red row on top
    assert ((bottom[:, 2] > 0.9) & (bottom[:, 0] < 0.1)).mean() > 0.1
    with pytest.raises(ValueError, match="same"):
        write_filmstrip({"a": [red], "b": [red, red]}, tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()


def test_course_poses_follow_the_course():
    from airvla_synth.scene.spec import load_scene
    from airvla_synth.stages.preview import course_poses

    spec = load_scene("gate_left")
    T = course_poses(spec, 6)
    np.testing.assert_allclose(T[0, :3, 3], spec.course.start_position)
    np.testing.assert_allclose(T[-1, :3, 3], spec.course.after_gate)
    pts = np.array([spec.course.start_position, spec.gate.center, spec.course.after_gate])
    arc = np.linalg.norm(np.diff(pts, axis=0), axis=1).sum() / 5
    steps = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    assert np.all(steps <= arc + 1e-9) and np.isclose(steps, arc).sum() >= 4   # even by arc length (one corner)
    fwd = T[0, :3, 0]                                               # body x faces the gate
    to_gate = np.asarray(spec.gate.center) - T[0, :3, 3]
    to_gate[2] = 0
    assert fwd @ to_gate / np.linalg.norm(to_gate) > 0.999 and abs(fwd[2]) < 1e-12


def test_render_command_writes_filmstrip(tmp_path):
    import matplotlib.image as mpimg

    from airvla_synth.cli import main
    from airvla_synth.scene.spec import load_scene
    from airvla_synth.splats.ply import save_ply

    spec = load_scene("ci_tiny")
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(spec.room.min), np.asarray(spec.room.max)
    n = 3000
    g = Gaussians.from_colors(rng.uniform(lo, hi, (n, 3)), rng.normal(size=(n, 4)), rng.uniform(0.02, 0.1, (n, 3)),
                              rng.uniform(0.3, 0.9, n), rng.uniform(0, 1, (n, 3)))
    ply = tmp_path / "random.ply"
    save_ply(g, ply)
    work = tmp_path / "work"
    rc = main(["render", "--config", "ci_tiny", "--poses", "3", f"work_dir={work}", f"splat={ply}",
               "render.backend=cpu"])
    assert rc == 0
    img = mpimg.imread(work / "filmstrip.png")
    assert img.shape[1] > img.shape[0] * 0.9 and img[..., :3].std() > 0.05
    assert main(["render", "--config", "ci_tiny", "--poses", "0", f"work_dir={work}", f"splat={ply}"]) == 2


def test_cpu_covariances_match_geometry_rotation():
    from airvla_synth.render import cpu as render_cpu

    rng = np.random.default_rng(9)
    g = random_scene(rng, 50)
    R = geo.quat_to_rotmat(g.quats.astype(np.float64))
    S = R @ (np.eye(3) * g.scales[:, None, :].astype(np.float64) ** 2) @ np.swapaxes(R, 1, 2)
    cov = render_cpu.prepare(g).cov3d
    np.testing.assert_allclose(cov, S[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]], rtol=1e-5, atol=1e-9)


def test_real_splat_renders_the_same_on_cpu_and_torch(shared_data):
    """A real trained splat (shared data): non-empty render, cpu and torch backends agree."""
    from airvla_synth.splats.ply import load_ply

    g = load_ply(shared_data / "splats" / "donut.ply")
    assert len(g) == 45624
    g = g.subset(slice(None, None, 3))                              # a third of it keeps the test short
    c = np.median(g.means, axis=0)
    radius = np.percentile(np.linalg.norm(g.means - c, axis=1), 90)
    cam = Camera.from_fov(geo.look_at(c + radius * np.array([3.0, 0.8, 1.5]), c), 50.0, 48, 48)
    a = render(g, cam, backend="cpu", background=(1.0, 1.0, 1.0))
    b = render(g, cam, backend="torch", background=(1.0, 1.0, 1.0))
    assert 0.2 < a.alpha.mean() < 0.95 and a.rgb.std() > 0.1
    assert psnr(a.rgb, b.rgb) >= 40.0
    assert np.abs(a.alpha - b.alpha).max() < 1e-3


def test_cpu_culls_nothing_visible_near_the_image_edges():
    """Round Gaussians centred outside the image whose 1/255 ellipses reach a few pixels into it, in
    clusters of one 256-Gaussian block each (the block cull's unit): neither the block cull nor the
    per-Gaussian cheap cull may drop them (their bounds are tight for round Gaussians)."""
    rng = np.random.default_rng(21)
    cam = look_camera(48, 40, hfov=70.0)
    means = []
    for k, slope in enumerate(np.linspace(0.72, 1.05, 13)):      # x/z or y/z beyond the half-FOV (0.70 / 0.58)
        for axis, sign in ((0, -1), (0, 1), (1, -1), (1, 1)):
            c = np.array([0.0, 0.0, 2.0])
            c[1 - axis] = (k / 12 - 0.5) * (1.0 if axis == 0 else 1.2)   # spread along the edge
            c[axis] = sign * (slope if axis == 0 else slope * 40 / 48) * c[2]
            means.append(c + rng.normal(scale=1e-4, size=(256, 3)))
    m = np.concatenate(means)
    n = len(m)
    g = Gaussians(m, np.tile([1.0, 0, 0, 0], (n, 1)), np.full((n, 3), 0.12), np.full(n, 0.05),
                  rng.normal(scale=0.5, size=(n, 1, 3)))
    ref_rgb, _, ref_alpha, _ = reference_render(g, cam)
    r = render(g, cam, backend="cpu")
    edges = np.concatenate([ref_alpha[:, 0], ref_alpha[:, -1], ref_alpha[0], ref_alpha[-1]])
    assert (edges > 0.01).mean() > 0.15 and ref_alpha[15:25, 18:30].max() == 0  # reach the edges only
    assert psnr(r.rgb, ref_rgb) >= 40.0
    assert np.abs(r.alpha - ref_alpha).max() < 1e-3


def test_equal_depths_composite_in_index_order():
    """Two overlapping Gaussians at the same camera z: the one listed first is in front (stable order)."""
    m = [[-0.02, 0.0, 2.0], [0.02, 0.0, 2.0]]
    red_first = Gaussians.from_colors(m, [[1, 0, 0, 0]] * 2, [[0.1] * 3] * 2, [0.9, 0.9], [[1, 0, 0], [0, 0, 1]])
    blue_first = Gaussians.from_colors(m[::-1], [[1, 0, 0, 0]] * 2, [[0.1] * 3] * 2, [0.9, 0.9],
                                       [[0, 0, 1], [1, 0, 0]])
    cam = look_camera(32, 32)
    a, b = render(red_first, cam, backend="cpu"), render(blue_first, cam, backend="cpu")
    centre = a.rgb[16, 16]
    assert centre[0] > centre[2] + 0.3                                        # red drawn in front
    assert b.rgb[16, 16][2] > b.rgb[16, 16][0] + 0.3
    for g, r in ((red_first, a), (blue_first, b)):
        assert psnr(r.rgb, reference_render(g, cam)[0]) >= 40.0


@pytest.mark.parametrize("n_scene", [256 * 3, 1000])
def test_static_scene_renders_equal_the_concatenated_splat(n_scene):
    """`StaticScene` (the room prepared once, the moving part per call) gives the images of rendering
    the concatenated splat, for a part starting on a block boundary and inside a block, as it moves."""
    from airvla_synth.render.api import StaticScene

    rng = np.random.default_rng(n_scene)
    scene = random_scene(rng, n_scene, degree=1)
    static = StaticScene(scene, "cpu")
    cams = [look_camera(T_WC=geo.make_transform(np.eye(3), [x, 0, 0])) for x in (-0.2, 0.2)]
    for step in range(3):
        part = random_scene(np.random.default_rng(100 + step), 40, degree=0, depth=(1.0 + step, 2.0 + step))
        got = static.render(part, cams)
        want = render_batch(Gaussians.concatenate([scene, part]), cams, backend="cpu")
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a.rgb, b.rgb)
            np.testing.assert_array_equal(a.depth, b.depth)
    alone = static.render(None, cams[:1])[0]
    np.testing.assert_array_equal(alone.rgb, render(scene, cams[0], backend="cpu").rgb)


def test_moved_prepared_splat_equals_preparing_the_moved_splat():
    """`Prepared.moved(T)` (means and covariances moved, the rest shared) equals `prepare` of the
    moved splat to float32 rounding; a splat with view-dependent colour is refused."""
    from airvla_synth.render import cpu as render_cpu

    g = random_scene(np.random.default_rng(5), 700, degree=0)
    T = geo.make_transform(geo.quat_to_rotmat(geo.quat_from_yaw(0.7)) @ geo.quat_to_rotmat(
        np.array([np.cos(0.3), np.sin(0.3), 0.0, 0.0])), [0.4, -1.2, 2.0])
    got, want = render_cpu.prepare(g).moved(T), render_cpu.prepare(g.transformed(T))
    np.testing.assert_allclose(got.means, want.means, rtol=0, atol=2e-6)
    scale = np.abs(want.cov3d).max(axis=1, keepdims=True)
    np.testing.assert_allclose(got.cov3d / scale, want.cov3d / scale, rtol=0, atol=2e-6)
    for name in ("reach", "qmax", "colors0", "opacities", "block_radius", "block_reach"):
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=1e-5, err_msg=name)
    np.testing.assert_allclose(got.block_centre, want.block_centre, atol=2e-6)
    with pytest.raises(ValueError, match="degree-0"):
        render_cpu.prepare(random_scene(np.random.default_rng(6), 10, degree=1)).moved(T)


@pytest.mark.parametrize("degree", [0, 1])
def test_static_scene_renders_a_posed_part_as_the_moved_part(degree):
    """`StaticScene.render(part, pose=T)` (the part in its own frame, prepared once and moved per call
    on the cpu backend) gives the images of rendering ``part.transformed(T)``: to float32 rounding
    for a degree-0 part, exactly for one with view-dependent colour (which is moved as Gaussians)."""
    from airvla_synth.render.api import StaticScene

    scene = random_scene(np.random.default_rng(7), 600, degree=1)
    part = random_scene(np.random.default_rng(8), 60, degree=degree, spread=0.3, depth=(-0.3, 0.3))
    posed, moved = StaticScene(scene, "cpu"), StaticScene(scene, "cpu")
    cam = look_camera(64, 48)
    for x, yaw in ((-0.3, 0.0), (0.0, 0.8), (0.35, 2.0)):
        T = geo.make_transform(geo.quat_to_rotmat(geo.quat_from_yaw(yaw)), [x, 0.1, 2.5])
        a = posed.render(part, [cam], pose=T)[0]
        b = moved.render(part.transformed(T), [cam])[0]
        assert np.abs(b.rgb - render(scene, cam, backend="cpu").rgb).max() > 0.05   # the part is in view
        if degree == 0:
            assert psnr(a.rgb, b.rgb) >= 90.0 and np.abs(a.alpha - b.alpha).max() < 1e-4
        else:
            np.testing.assert_array_equal(a.rgb, b.rgb)
    if degree == 0:   # many distinct parts (a drone at many apertures): the prepared ones kept are bounded
        from airvla_synth.render.api import POSED_PARTS_KEPT

        for k in range(POSED_PARTS_KEPT + 4):
            posed.render(part.subset(slice(k, None)), [cam], pose=T)
        assert len(posed._parts) == POSED_PARTS_KEPT


@pytest.mark.parametrize("threshold", ["_TILE_SORT_FROM", "_SERIAL_LISTS_BELOW"])
def test_serial_and_parallel_phases_give_the_same_image(monkeypatch, threshold):
    """The cpu kernel depth sorts few survivors' whole list in one thread and many survivors' tile
    lists in the rasterizer's threads, and gathers and bins few survivors in one thread: both ways give the same
    image (the same front-to-back order, ties by index included: a tenth of the depths are repeated;
    the same tile lists)."""
    from airvla_synth.render import cpu as render_cpu

    rng = np.random.default_rng(31)
    g = random_scene(rng, 3000, degree=0, scale=(0.02, 0.08))
    g.means[::10, 2] = g.means[1::10, 2]                             # equal camera z, different index
    cam = look_camera(64, 48)
    images = []
    before = render_cpu.numba.get_num_threads()
    assert render_cpu.set_threads(2) == 2       # per-tile sorting and parallel binning need two threads
    try:
        for below in (10**9, 0):
            if threshold == "_SERIAL_LISTS_BELOW":   # per threading layer
                monkeypatch.setattr(render_cpu, threshold, dict.fromkeys(render_cpu._SERIAL_LISTS_BELOW, below))
            else:
                monkeypatch.setattr(render_cpu, threshold, below)
            images.append(render(g, cam, backend="cpu"))
    finally:
        render_cpu.set_threads(before)
    np.testing.assert_array_equal(images[0].rgb, images[1].rgb)
    np.testing.assert_array_equal(images[0].depth, images[1].depth)
    assert psnr(images[0].rgb, reference_render(g, cam)[0]) >= 40.0


@pytest.mark.parametrize("depths", ["one", "narrow", "medium", "wide"])
@pytest.mark.parametrize("length", [5, 47, 300, 5000])
def test_depth_sort_is_the_stable_argsort_for_any_depth_span(depths, length):
    """The depth sort (of a tile's list or of the whole list) uses as many radix passes as the span of
    z bits needs (none for one depth, one for a narrow span, up to three for z from 1 cm to 1 km) and
    insertion below 48 entries: each is the stable sort by z, ties by slot."""
    from airvla_synth.render import cpu as render_cpu

    rng = np.random.default_rng(length)
    z = {"one": np.full(length, 2.5), "narrow": 2.5 + rng.integers(0, 600, length) * 2.0**-22,
         "medium": rng.uniform(2.0, 2.06, length),
         "wide": np.exp(rng.uniform(np.log(0.01), np.log(1000.0), length))}[depths]
    zkey = z.astype(np.float32)
    zkey[::7] = zkey[1::7][: len(zkey[::7])]                         # repeated depths at other slots
    slots = np.sort(rng.choice(1 << 20, length, replace=False))      # a list is in slot order
    entries = (zkey.view(np.uint32).astype(np.uint64) << np.uint64(32)) | slots.astype(np.uint64)
    expect = slots[np.argsort(zkey, kind="stable")]
    hist = np.empty((1 << render_cpu._MAX_DIGIT_BITS) + 1, np.int64)

    pairs = np.concatenate([np.zeros(3, np.uint64), entries, np.zeros(2, np.uint64)])   # a tile's range
    render_cpu._sort_range(pairs, 3, 3 + length, np.empty(length, np.uint64), hist)
    np.testing.assert_array_equal(pairs[3:3 + length] & np.uint64(0xFFFFFFFF), expect)
    assert not pairs[:3].any() and not pairs[-2:].any()

    trange = rng.integers(0, 1 << 62, 1 << 20)
    whole, tiles = entries.copy(), np.empty(length, np.int64)
    render_cpu._sort_all(whole, length, np.empty(length, np.uint64), hist, trange, tiles)
    np.testing.assert_array_equal(whole & np.uint64(0xFFFFFFFF), expect)
    np.testing.assert_array_equal(tiles, trange[expect])


def test_a_window_of_tiles_renders_the_whole_images_pixels():
    """`render_prepared(window=...)` gives, bit for bit, those pixels of the whole render (what the fixed
    external view renders again around the drone), and refuses a window that is not whole tiles."""
    from airvla_synth.render import cpu as render_cpu

    g = random_scene(np.random.default_rng(5), 800, degree=1)
    c = look_camera(72, 56)
    prep = render_cpu.prepare(g)
    args = (c.T_CW, c.fx, c.fy, c.cx, c.cy, c.width, c.height, np.array([0.1, 0.2, 0.3]))
    whole = render_cpu.render_prepared(prep, *args)
    for x0, y0, w, h in ((16, 16, 32, 16), (0, 32, 72, 24), (64, 0, 8, 56)):
        part = render_cpu.render_prepared(prep, *args, window=(x0, y0, w, h))
        for a, b in zip(part, whole, strict=True):
            np.testing.assert_array_equal(a, b[y0:y0 + h, x0:x0 + w])
    with pytest.raises(ValueError, match="tiles"):
        render_cpu.render_prepared(prep, *args, window=(8, 0, 16, 16))


def test_pixel_reach_holds_every_pixel_the_part_draws():
    """`pixel_reach` (projection only) bounds every pixel a part's render reaches (alpha > 0), hugs
    it to within a few pixels (a box bounds its ellipse, not only the pixel centres inside it), and
    is None for a part behind the camera."""
    from airvla_synth.render import cpu as render_cpu

    c = look_camera(96, 64)
    args = (c.T_CW, c.fx, c.fy, c.cx, c.cy, c.width, c.height)
    for seed in range(4):
        part = random_scene(np.random.default_rng(40 + seed), 30, degree=0, scale=(0.01, 0.05), depth=(1.5, 3.0))
        prep = render_cpu.prepare(part)
        alpha = render_cpu.render_prepared(prep, *args, np.zeros(3))[2]
        rows, cols = np.nonzero(alpha > 0.0)
        j0, j1, i0, i1 = render_cpu.pixel_reach(prep, *args)
        assert j0 <= cols.min() and cols.max() <= j1 and i0 <= rows.min() and rows.max() <= i1
        assert cols.min() - j0 <= 4 and j1 - cols.max() <= 4 and rows.min() - i0 <= 4 and i1 - rows.max() <= 4
    behind = random_scene(np.random.default_rng(9), 30, degree=0, depth=(-3.0, -1.0))
    assert render_cpu.pixel_reach(render_cpu.prepare(behind), *args) is None


def test_pixels_running_beside_stopped_ones_keep_compositing():
    """Opaque discs in front (six layers each, so their cores stop at T < 1e-4) over a layer of
    Gaussians behind: tiles hold stopped pixels, running ones, and rows where running pixels lie
    between stopped ones. The rasterizer's running-pixel masks must leave every running pixel its
    contributions from behind: the image equals the per-pixel reference to float precision."""
    rng = np.random.default_rng(5)
    cam = look_camera(48, 40)
    px = np.array([[19, 12], [28, 12], [4, 27], [12, 27], [36, 30], [44, 30], [23, 35]], float)  # (u, v)
    discs = np.stack([(px[:, 0] - cam.cx) / cam.fx * 1.5, (px[:, 1] - cam.cy) / cam.fy * 1.5, np.full(7, 1.5)], 1)
    front = np.repeat(discs, 6, axis=0) + rng.normal(scale=1e-4, size=(42, 3))
    back = np.stack([rng.uniform(-2.2, 2.2, 300), rng.uniform(-1.8, 1.8, 300), rng.uniform(3.0, 5.0, 300)], axis=1)
    m = np.concatenate([front, back])
    n = len(m)
    scales = np.concatenate([np.full((42, 3), 0.12), rng.uniform(0.03, 0.2, (300, 3))])
    opac = np.concatenate([np.full(42, 0.999), rng.uniform(0.1, 0.6, 300)])
    g = Gaussians(m, rng.normal(size=(n, 4)), scales, opac, rng.normal(scale=0.5, size=(n, 1, 3)))
    ref_rgb, ref_depth, ref_alpha, stopped = reference_render(g, cam)
    tiles = [stopped[y:y + 16, x:x + 16] for y in range(0, 40, 16) for x in range(0, 48, 16)]
    assert sum(t.any() and not t.all() for t in tiles) >= 3           # tiles with both kinds of pixel
    between = [row for row in stopped if row.any() and np.flatnonzero(row).size
               and (~row[np.flatnonzero(row)[0]:np.flatnonzero(row)[-1] + 1]).any()]
    assert len(between) >= 3                                          # running pixels between stopped ones
    r = render(g, cam, backend="cpu")
    assert np.abs(r.rgb - ref_rgb).max() < 1e-4
    assert np.abs(r.alpha - ref_alpha).max() < 1e-5
    assert np.abs(r.depth - ref_depth)[ref_alpha > 0.05].max() < 1e-4


def test_phase_times_add_up_to_the_render_and_change_nothing():
    """`render_prepared(phase_seconds=...)` adds each phase's wall time to the dict (profiling) and
    leaves the image as it is; the phases together take no longer than the call (none is counted
    twice), and a second render adds to the same entries."""
    import time

    from airvla_synth.render import cpu as render_cpu

    rng = np.random.default_rng(9)
    g = random_scene(rng, 400, degree=1)
    cam = look_camera(64, 48)
    prep = render_cpu.prepare(g)
    args = (prep, cam.T_CW, cam.fx, cam.fy, cam.cx, cam.cy, 64, 48, np.zeros(3))
    plain = render_cpu.render_prepared(*args)
    phases: dict[str, float] = {}
    t0 = time.perf_counter()
    timed = render_cpu.render_prepared(*args, phase_seconds=phases)
    wall = time.perf_counter() - t0
    for a, b in zip(plain, timed, strict=True):
        np.testing.assert_array_equal(a, b)
    assert set(phases) == set(render_cpu.PHASES) and all(v > 0.0 for v in phases.values())
    assert sum(phases.values()) <= wall
    once = dict(phases)
    render_cpu.render_prepared(*args, phase_seconds=phases)
    assert all(phases[k] > once[k] for k in once)


def test_pixel_exp2_matches_numpy_over_its_range():
    """The rasterizer's per-pixel exponential (`_exp2_f32`: 2^x in float32, no libm call) against
    numpy's float64 exp2: within 3e-7 relative over [-8, 0] (where alpha = o exp(-q/2) >= 1/255
    lies) and over the rest of [-125, 0], and 2^-125 below that (far under 1/255, never kept)."""
    from numba import njit

    from airvla_synth.render import cpu as render_cpu

    @njit
    def exp2s(x, out):
        for i in range(x.shape[0]):
            out[i] = render_cpu._exp2_f32(x[i])

    rng = np.random.default_rng(3)
    for lo in (-8.0, -125.0):
        x = np.concatenate([rng.uniform(lo, 0.0, 100_000), [0.0, -0.0, lo, -1e-7, -0.5, -1.5]]).astype(np.float32)
        got = np.empty_like(x)
        exp2s(x, got)
        np.testing.assert_allclose(got, np.exp2(x.astype(np.float64)), rtol=3e-7, atol=0)
    far = np.array([-125.5, -200.0, -1e4, -np.inf], np.float32)
    got = np.empty_like(far)
    exp2s(far, got)
    np.testing.assert_allclose(got, 2.0 ** -125, rtol=3e-7)
