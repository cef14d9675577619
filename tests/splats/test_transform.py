"""A splat from another tool's frame brought into the mocap frame (`airvla_synth.splats.transform`):
renders from a world camera equal the original's from the camera mapped into its frame, rotated SH
checked against real spherical harmonics written here from the associated Legendre functions, round
trips, nerfstudio's dataparser_transforms.json semantics, and every bad file a named InputError."""

from __future__ import annotations

import json
from math import factorial

import numpy as np
import pytest

from airvla_synth import geometry as geo
from airvla_synth.errors import InputError
from airvla_synth.geometry import Similarity
from airvla_synth.render.api import render
from airvla_synth.render.sh import eval_sh
from airvla_synth.scene.cameras import Camera
from airvla_synth.splats.gaussians import Gaussians
from airvla_synth.splats.ply import load_ply
from airvla_synth.splats.sh_rotation import band_rotations, rotate_sh
from airvla_synth.splats.transform import read_splat_transform, transform_gaussians

# ----------------------------------------------------------------------------- independent SH reference


def legendre_cs(l: int, m: int, x: np.ndarray) -> np.ndarray:
    """Associated Legendre P_l^m(x), m >= 0, with the Condon-Shortley phase (-1)^m (textbook recurrence)."""
    p_mm = (-1.0) ** m * float(np.prod(np.arange(1, 2 * m, 2))) * (1.0 - x * x) ** (m / 2.0)
    if l == m:
        return p_mm
    p_next = x * (2 * m + 1) * p_mm
    for ll in range(m + 2, l + 1):
        p_mm, p_next = p_next, ((2 * ll - 1) * x * p_next - (ll + m - 1) * p_mm) / (ll - m)
    return p_next


def real_sh_basis(dirs: np.ndarray, degree: int = 3) -> np.ndarray:
    """[N, (degree+1)^2] real orthonormal SH with the Condon-Shortley phase, k = l^2 + l + m:
    sqrt(2) K P_l^|m|(cos theta) cos(m phi) (m > 0), sin(|m| phi) (m < 0), K P_l^0 (m = 0)."""
    d = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    cos_t, phi = d[:, 2], np.arctan2(d[:, 1], d[:, 0])
    cols = []
    for l in range(degree + 1):
        for m in range(-l, l + 1):
            am = abs(m)
            k = np.sqrt((2 * l + 1) / (4 * np.pi) * factorial(l - am) / factorial(l + am))
            p = legendre_cs(l, am, cos_t)
            if m == 0:
                cols.append(k * p)
            elif m > 0:
                cols.append(np.sqrt(2.0) * k * p * np.cos(m * phi))
            else:
                cols.append(np.sqrt(2.0) * k * p * np.sin(am * phi))
    return np.stack(cols, axis=1)


def sh_colour(sh: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """sum_k Y_k(d) sh[:, k] for sh [N, K, 3] with the reference basis."""
    basis = real_sh_basis(dirs, int(round(np.sqrt(sh.shape[1]))) - 1)
    return np.einsum("nk,nkc->nc", basis, sh.astype(np.float64))


def random_rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    return geo.quat_to_rotmat(q / np.linalg.norm(q))


def random_similarity(rng) -> Similarity:
    return Similarity(float(np.exp(rng.uniform(np.log(0.3), np.log(3.0)))), random_rotation(rng), rng.uniform(-3, 3, 3))


def random_sh(rng, n: int, dc_rgb: np.ndarray | None = None) -> np.ndarray:
    """Degree-3 SH of a trained splat's magnitude: DC from a colour in [0.15, 0.85], bands 1/2/3 with
    std 0.15 / 0.09 / 0.06 (f_rest of real 3DGS scenes is mostly within +-0.3)."""
    rgb = rng.uniform(0.15, 0.85, (n, 3)) if dc_rgb is None else dc_rgb
    sh = np.zeros((n, 16, 3))
    sh[:, 0] = (rgb - 0.5) / 0.28209479177387814
    for l, std in ((1, 0.15), (2, 0.09), (3, 0.06)):
        sh[:, l * l:(l + 1) ** 2] = rng.normal(scale=std, size=(n, 2 * l + 1, 3))
    return sh


def psnr(a, b) -> float:
    mse = float(np.mean((np.asarray(a, float) - np.asarray(b, float)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(1.0 / mse)


def camera_in_splat_frame(sim: Similarity, cam_W: Camera) -> Camera:
    """The world camera seen from the splat's frame, written out: R_SC = R^T R_WC, centre R^T (c - t) / s."""
    R, t, s = sim.rotation, sim.translation, sim.scale
    T_SC = np.eye(4)
    T_SC[:3, :3] = R.T @ cam_W.T_WC[:3, :3]
    T_SC[:3, 3] = R.T @ (cam_W.T_WC[:3, 3] - t) / s
    return cam_W.with_pose(T_SC)


# ----------------------------------------------------------------------------- SH rotation


def test_reference_basis_is_the_renderers():
    """The renderer's basis (eval_sh on one-hot coefficients) is the Condon-Shortley real SH written here."""
    rng = np.random.default_rng(1)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    renderer = eval_sh(np.broadcast_to(np.eye(16), (500, 16, 16)), d, 3)
    assert np.abs(renderer - real_sh_basis(d)).max() < 1e-12


@pytest.mark.parametrize("seed", range(6))
def test_rotated_sh_in_rotated_directions_equals_original(seed):
    """f'(R d) = f(d) for rotate_sh(f, R), every degree 0-3, with the reference basis; D_l orthogonal and a
    representation (D(R1 R2) = D(R1) D(R2))."""
    rng = np.random.default_rng(seed)
    R = random_rotation(rng)
    n = 400
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for degree in range(4):
        sh = rng.normal(scale=0.3, size=(n, (degree + 1) ** 2, 3))
        err = np.abs(sh_colour(rotate_sh(sh, R), d @ R.T) - sh_colour(sh, d)).max()
        assert err < 1e-12, (degree, err)
        sh32 = sh.astype(np.float32)
        err32 = np.abs(sh_colour(rotate_sh(sh32, R), d @ R.T) - sh_colour(sh32, d)).max()
        assert rotate_sh(sh32, R).dtype == np.float32 and err32 < 2e-6, (degree, err32)
    R2 = random_rotation(rng)
    for D12, D1, D2 in zip(band_rotations(R @ R2), band_rotations(R), band_rotations(R2), strict=True):
        assert np.abs(D12 - D1 @ D2).max() < 1e-13
        assert np.abs(D1 @ D1.T - np.eye(len(D1))).max() < 1e-13


def test_sh_rotation_about_z_turns_each_order_by_m_phi():
    """A rotation by phi about z turns the (m, -m) pair of every band by m phi: the renderer's band-1
    coefficient of -y (k = 1) goes to -(cos phi) y + (sin phi) x, i.e. onto k = 1 and k = 3."""
    phi = 0.7
    R = geo.quat_to_rotmat(geo.quat_from_yaw(phi))
    for l, D in enumerate(band_rotations(R)):
        assert np.isclose(D[l, l], 1.0)  # m = 0 is invariant
        for m in range(1, l + 1):
            plus, minus = l + m, l - m
            block = D[np.ix_([minus, plus], [minus, plus])]
            assert np.allclose(block, [[np.cos(m * phi), np.sin(m * phi)], [-np.sin(m * phi), np.cos(m * phi)]],
                               atol=1e-14)


def test_gaussians_transformed_rotates_sh_and_keeps_degree_zero_as_is():
    rng = np.random.default_rng(3)
    n = 200
    g = Gaussians(rng.normal(size=(n, 3)), rng.normal(size=(n, 4)), rng.uniform(0.01, 0.1, (n, 3)),
                  rng.uniform(0.1, 0.9, n), random_sh(rng, n))
    T = geo.make_transform(random_rotation(rng), rng.normal(size=3))
    moved = g.transformed(T)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    err = np.abs(sh_colour(moved.sh, d @ T[:3, :3].T) - sh_colour(g.sh, d)).max()
    assert err < 2e-6
    flat = Gaussians.from_colors(g.means, g.quats, g.scales, g.opacities, rng.uniform(0, 1, (n, 3)))
    assert np.array_equal(flat.transformed(T).sh, flat.sh)


# ----------------------------------------------------------------------------- the Must-show: renders agree


def _render_pair(g_S: Gaussians, sim: Similarity, cam_W: Camera):
    g_W = transform_gaussians(g_S, sim)
    world = render(g_W, cam_W, backend="cpu")
    original = render(g_S, camera_in_splat_frame(sim, cam_W), backend="cpu")
    return g_W, world, original


def _world_camera(rng, centre_W: np.ndarray, radius_W: float, width: int = 128, height: int = 96) -> Camera:
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    eye = centre_W + 3.0 * radius_W * direction
    return Camera.from_fov(geo.look_at(eye, centre_W, up=(0.0, 0.0, 1.0)), 60.0, width, height)


@pytest.mark.parametrize("seed", range(3))
def test_degree3_splat_through_random_similarity_renders_the_same(seed):
    """A degree-3 splat (realistic SH) imported through a random similarity renders,
    from a world camera, the image of the original from that camera mapped into the splat frame (>= 40 dB),
    alpha equal, depth x s; with its SH left unrotated it does not."""
    rng = np.random.default_rng(100 + seed)
    sim = random_similarity(rng)
    n = 3000
    centre_S, radius_S = rng.uniform(-2, 2, 3), 1.0
    u = rng.normal(size=(n, 3))
    means = centre_S + radius_S * u / np.linalg.norm(u, axis=1, keepdims=True) * rng.uniform(0.3, 1.0, (n, 1))
    g_S = Gaussians(means, rng.normal(size=(n, 4)), rng.uniform(0.01, 0.08, (n, 3)) * radius_S,
                    rng.uniform(0.2, 0.95, n), random_sh(rng, n))
    cam_W = _world_camera(rng, sim.apply(centre_S), sim.scale * radius_S)
    g_W, world, original = _render_pair(g_S, sim, cam_W)
    assert g_W.sh_degree == 3
    assert world.alpha.mean() > 0.3  # the splat fills the view
    value = psnr(world.rgb, original.rgb)
    assert value >= 40.0, value
    assert np.abs(world.alpha - original.alpha).max() < 1e-3
    hit = world.alpha > 0.5
    assert np.allclose(world.depth[hit], sim.scale * original.depth[hit], rtol=1e-3)
    unrotated = Gaussians(g_W.means, g_W.quats, g_W.scales, g_W.opacities, g_S.sh)
    control = psnr(render(unrotated, cam_W, backend="cpu").rgb, original.rgb)
    assert control < value - 10.0, (control, value)
    print(f"seed {seed}: s={sim.scale:.3f} PSNR {value:.1f} dB (SH unrotated: {control:.1f} dB)")


def test_real_donut_with_random_sh_renders_the_same(shared_data):
    """The real donut splat with random degree-3 SH added, through a random similarity."""
    rng = np.random.default_rng(7)
    donut = load_ply(shared_data / "splats" / "donut.ply")
    g_S = Gaussians(donut.means, donut.quats, donut.scales, donut.opacities,
                    random_sh(rng, len(donut), dc_rgb=donut.colors))
    sim = random_similarity(rng)
    centre_S = donut.means.mean(0)
    radius_S = float(np.percentile(np.linalg.norm(donut.means - centre_S, axis=1), 95))
    cam_W = _world_camera(rng, sim.apply(centre_S), sim.scale * radius_S, 160, 120)
    _, world, original = _render_pair(g_S, sim, cam_W)
    value = psnr(world.rgb, original.rgb)
    assert world.alpha.mean() > 0.2 and value >= 40.0, value
    print(f"donut: s={sim.scale:.3f} PSNR {value:.1f} dB")


# ----------------------------------------------------------------------------- round trips


def test_similarity_algebra():
    rng = np.random.default_rng(4)
    a, b = random_similarity(rng), random_similarity(rng)
    p = rng.normal(size=(50, 3))
    assert np.allclose(a.inverse().apply(a.apply(p)), p, atol=1e-12)
    assert np.allclose((a @ b).apply(p), a.apply(b.apply(p)), atol=1e-12)
    assert np.allclose(a.inverse().matrix(), np.linalg.inv(a.matrix()), atol=1e-12)
    assert np.allclose(a.matrix() @ np.c_[p, np.ones(50)].T, np.c_[a.apply(p), np.ones(50)].T, atol=1e-12)
    back = Similarity.from_matrix(a.matrix())
    assert np.isclose(back.scale, a.scale) and np.allclose(back.rotation, a.rotation, atol=1e-12)
    assert np.allclose(back.translation, a.translation)


def test_transform_then_inverse_gives_the_splat_back():
    rng = np.random.default_rng(5)
    n = 500
    g = Gaussians(rng.normal(size=(n, 3)) * 2, rng.normal(size=(n, 4)), rng.uniform(0.01, 0.2, (n, 3)),
                  rng.uniform(0.1, 0.9, n), random_sh(rng, n))
    sim = random_similarity(rng)
    moved = transform_gaussians(g, sim)
    assert np.allclose(moved.means, sim.apply(g.means), atol=1e-5 * sim.scale * 6)
    assert np.allclose(moved.scales, g.scales * sim.scale, rtol=1e-6)
    back = transform_gaussians(moved, sim.inverse())
    assert np.abs(back.means - g.means).max() < 1e-5
    assert np.allclose(back.scales, g.scales, rtol=1e-5)
    q0, q1 = (q / np.linalg.norm(q, axis=1, keepdims=True) for q in (g.quats, back.quats))
    assert np.abs(np.abs(np.sum(q1 * q0, axis=1)) - 1.0).max() < 1e-6  # same rotation (q ~ -q)
    assert np.abs(back.sh - g.sh).max() < 1e-5
    assert np.array_equal(back.opacities, g.opacities)


def _write(tmp_path, name: str, data) -> object:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def test_similarity_files_both_directions(tmp_path):
    rng = np.random.default_rng(6)
    sim = random_similarity(rng)
    forward = read_splat_transform(_write(tmp_path, "a.json", {"T_mocap_splat": sim.matrix().tolist()}))
    backward = read_splat_transform(_write(tmp_path, "b.json", {"T_splat_mocap": sim.inverse().matrix().tolist(),
                                                                "note": "ignored"}))
    p = rng.normal(size=(20, 3))
    for got in (forward, backward):
        assert np.allclose(got.apply(p), sim.apply(p), atol=1e-10)
        assert np.isclose(got.scale, sim.scale)


# ----------------------------------------------------------------------------- nerfstudio semantics


def test_nerfstudio_dataparser_transforms_maps_back_to_the_original_frame(tmp_path):
    """p_ns = scale (R p + t) as nerfstudio applies it; the file read back maps p_ns to R^T (p_ns / scale - t) = p.
    The values are written as float32, as nerfstudio's tensor.tolist() writes them."""
    rng = np.random.default_rng(8)
    R = geo.quat_to_rotmat(geo.quat_from_euler_zyx(0.3, -0.5, 2.0))
    t = np.array([0.4, -1.2, 0.25])
    scale = 0.2317
    transform = np.c_[R, t].astype(np.float32)
    path = _write(tmp_path, "dataparser_transforms.json", {"transform": transform.tolist(), "scale": scale})
    sim = read_splat_transform(path)
    p = rng.uniform(-3, 3, (100, 3))
    p_ns = scale * (p @ R.T + t)
    assert np.abs(sim.apply(p_ns) - p).max() < 1e-5
    assert np.allclose(sim.apply(p_ns), (p_ns / scale - t) @ R, atol=1e-5)  # R^T (p_ns / s - t), row-vector form
    assert np.isclose(sim.scale, 1.0 / scale) and np.allclose(sim.rotation, R.T, atol=1e-6)
    # a splat exported in the nerfstudio frame lands on its original points, 4x4 "transform" accepted too
    n = len(p)
    g_ns = Gaussians(p_ns, np.tile([1.0, 0, 0, 0], (n, 1)), np.full((n, 3), 0.01), np.full(n, 0.5), random_sh(rng, n))
    four = _write(tmp_path, "four.json", {"transform": np.r_[transform, [[0, 0, 0, 1]]].tolist(), "scale": scale,
                                          "time-offset": 0.0})
    g = transform_gaussians(g_ns, read_splat_transform(four))
    assert np.abs(g.means - p).max() < 1e-5
    assert np.allclose(g.scales, 0.01 / scale, rtol=1e-5)
    assert np.allclose(geo.quat_to_rotmat(g.quats[0]), R.T, atol=1e-6)


# ----------------------------------------------------------------------------- bad files

_R_OK = geo.quat_to_rotmat(geo.quat_from_euler_zyx(0.1, 0.2, 0.3))
_NS_OK = np.c_[_R_OK, [0.1, 0.2, 0.3]].tolist()
_REFLECT = np.diag([1.0, 1.0, -1.0]) @ _R_OK
_SHEAR = _R_OK @ np.array([[1.0, 0.01, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def _similarity_matrix(A, t=(0.0, 0.0, 0.0), bottom=(0.0, 0.0, 0.0, 1.0)):
    return np.r_[np.c_[A, t], [bottom]].tolist()


BAD_FILES = [
    ("ns reflection", {"transform": np.c_[_REFLECT, [0, 0, 0]].tolist(), "scale": 1.0}, "transform", "reflection"),
    ("ns sheared", {"transform": np.c_[_SHEAR, [0, 0, 0]].tolist(), "scale": 1.0}, "transform",
     "not a scaled rotation"),
    ("ns scaled block", {"transform": np.c_[2.0 * _R_OK, [0, 0, 0]].tolist(), "scale": 1.0}, "transform",
     "scaled by 2"),
    ("ns singular", {"transform": np.c_[np.zeros((3, 3)), [0, 0, 0]].tolist(), "scale": 1.0}, "transform",
     "degenerate"),
    ("ns 3x3", {"transform": _R_OK.tolist(), "scale": 1.0}, "transform", "shape (3, 3)"),
    ("ns ragged", {"transform": [[1, 0, 0, 0], [0, 1, 0], [0, 0, 1, 0]], "scale": 1.0}, "transform", "3x4"),
    ("ns text", {"transform": "identity", "scale": 1.0}, "transform", "3x4"),
    ("ns nan", {"transform": [[float("nan"), 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]], "scale": 1.0}, "transform",
     "non-finite"),
    ("ns no scale", {"transform": _NS_OK}, "scale", "missing"),
    ("ns no transform", {"scale": 0.5}, "transform", "missing"),
    ("ns zero scale", {"transform": _NS_OK, "scale": 0.0}, "scale", "> 0"),
    ("ns negative scale", {"transform": _NS_OK, "scale": -2.0}, "scale", "> 0"),
    ("ns nan scale", {"transform": _NS_OK, "scale": float("nan")}, "scale", "> 0"),
    ("ns string scale", {"transform": _NS_OK, "scale": "1"}, "scale", "number"),
    ("4x4 reflection", {"T_mocap_splat": _similarity_matrix(2.0 * _REFLECT)}, "T_mocap_splat", "reflection"),
    ("4x4 non-uniform", {"T_splat_mocap": _similarity_matrix(_R_OK @ np.diag([1.0, 2.0, 1.0]))}, "T_splat_mocap",
     "not a scaled rotation"),
    ("4x4 zero", {"T_mocap_splat": _similarity_matrix(np.zeros((3, 3)))}, "T_mocap_splat", "degenerate"),
    ("4x4 projective", {"T_mocap_splat": _similarity_matrix(_R_OK, bottom=(0.0, 0.1, 0.0, 1.0))}, "T_mocap_splat",
     "last row"),
    ("4x4 3x4", {"T_mocap_splat": _NS_OK}, "T_mocap_splat", "4x4"),
    ("4x4 infinite", {"T_mocap_splat": _similarity_matrix(_R_OK, t=(0.0, float("inf"), 0.0))}, "T_mocap_splat",
     "non-finite"),
    ("4x4 both directions", {"T_mocap_splat": _similarity_matrix(_R_OK), "T_splat_mocap": _similarity_matrix(_R_OK)},
     "T_splat_mocap", "exactly one"),
    ("both kinds", {"transform": _NS_OK, "scale": 1.0, "T_mocap_splat": _similarity_matrix(_R_OK)}, "T_mocap_splat",
     "keep one"),
    ("no keys", {"rotation": _R_OK.tolist()}, "transform", "T_mocap_splat"),
    ("not an object", [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], None, "JSON object"),
    ("not json", "{transform: [", None, "not valid JSON"),
]


@pytest.mark.parametrize(("case", "content", "field", "fragment"), BAD_FILES, ids=[c[0] for c in BAD_FILES])
def test_bad_transform_files_name_the_file_and_field(tmp_path, case, content, field, fragment):
    # json.dumps writes NaN / Infinity, which Python's json reads back (as nerfstudio's writer would emit them)
    path = _write(tmp_path, "splat_transform.json", content)
    with pytest.raises(InputError) as info:
        read_splat_transform(path)
    err = info.value
    assert err.path == path and err.field == field, (err.path, err.field, str(err))
    assert str(path) in str(err) and fragment in str(err), str(err)
    if field:
        assert f": {field}: " in str(err)


def test_missing_transform_file(tmp_path):
    with pytest.raises(InputError, match="not found") as info:
        read_splat_transform(tmp_path / "nope.json")
    assert info.value.path == tmp_path / "nope.json"
