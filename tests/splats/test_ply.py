"""Splat PLY I/O: round trips, the real files of the shared test data (`shared_data`), every bad-file case."""

from __future__ import annotations

import numpy as np
import pytest

from airvla_synth import geometry as geo
from airvla_synth.errors import InputError
from airvla_synth.splats.gaussians import SH_C0, Gaussians
from airvla_synth.splats.ply import encode_ply, load_ply, read_header, save_ply

DONUT = "splats/donut.ply"
GUITAR = "splats/guitar.compressed.ply"


def random_gaussians(n: int, degree: int, seed: int = 0) -> Gaussians:
    rng = np.random.default_rng(seed)
    k = (degree + 1) ** 2
    return Gaussians(rng.normal(0, 2, (n, 3)), geo.quat_normalize(rng.normal(size=(n, 4))),
                     np.exp(rng.uniform(-6, 0, (n, 3))), rng.uniform(0.01, 0.99, n), rng.normal(0, 0.5, (n, k, 3)))


def assert_same(a: Gaussians, b: Gaussians, tol: float = 1e-6) -> None:
    assert len(a) == len(b)
    np.testing.assert_allclose(a.means, b.means, atol=tol, rtol=0)
    np.testing.assert_allclose(a.scales, b.scales, rtol=tol, atol=0)
    np.testing.assert_allclose(a.opacities, b.opacities, atol=tol, rtol=0)
    np.testing.assert_allclose(a.sh, b.sh, atol=tol, rtol=0)
    # q and -q are the same rotation
    dots = np.abs(np.sum(a.quats.astype(float) * b.quats, axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=tol)


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_round_trip_every_sh_degree(tmp_path, degree):
    g = random_gaussians(500, degree, seed=degree)
    path = save_ply(g, tmp_path / f"d{degree}.ply")
    back = load_ply(path)
    assert back.sh_degree == degree
    assert_same(g, back)
    names = [n for n, _ in read_header(path).element("vertex").properties]
    assert names[:9] == ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    assert names[-8:] == ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    assert sum(n.startswith("f_rest_") for n in names) == 3 * ((degree + 1) ** 2 - 1)


def test_file_layout_is_the_inria_one(tmp_path):
    """Read the bytes back independently: logit opacity, log scales, channel-major f_rest."""
    g = random_gaussians(7, 1, seed=3)
    data = encode_ply(g)
    body = data[data.index(b"end_header\n") + len(b"end_header\n"):]
    rows = np.frombuffer(body, dtype="<f4").reshape(7, -1)
    assert rows.shape[1] == 3 + 3 + 3 + 9 + 1 + 3 + 4
    np.testing.assert_allclose(rows[:, 0:3], g.means, atol=1e-6)
    np.testing.assert_allclose(rows[:, 3:6], 0.0)
    np.testing.assert_allclose(rows[:, 6:9], g.sh[:, 0], atol=1e-6)
    # f_rest_0..2 are the R channel's three degree-1 coefficients, then G, then B
    np.testing.assert_allclose(rows[:, 9:12], g.sh[:, 1:, 0], atol=1e-6)
    np.testing.assert_allclose(rows[:, 15:18], g.sh[:, 1:, 2], atol=1e-6)
    np.testing.assert_allclose(1 / (1 + np.exp(-rows[:, 18])), g.opacities, atol=1e-6)
    np.testing.assert_allclose(np.exp(rows[:, 19:22]), g.scales, rtol=1e-6)
    np.testing.assert_allclose(rows[:, 22:26], g.quats, atol=1e-7)


def _write_ply(path, names_types: list[tuple[str, str]], rows: np.ndarray, fmt: str = "binary_little_endian",
               extra_header: str = "") -> None:
    lines = ["ply", f"format {fmt} 1.0", f"element vertex {len(rows)}"]
    lines += [f"property {t} {n}" for n, t in names_types]
    path.write_bytes(("\n".join(lines) + "\n" + extra_header + "end_header\n").encode() + rows.tobytes())


def test_any_order_subset_and_types(tmp_path):
    """Properties in another order, doubles, big-endian, unnormalised quaternions, uchar colours."""
    n = 5
    rng = np.random.default_rng(1)
    q = rng.normal(size=(n, 4)) * 3.0
    cols = [("rot_2", "double"), ("x", "double"), ("scale_0", "float"), ("y", "double"), ("z", "double"),
            ("rot_0", "double"), ("opacity", "float"), ("scale_1", "float"), ("rot_3", "double"),
            ("scale_2", "float"), ("rot_1", "double"), ("red", "uchar"), ("green", "uchar"), ("blue", "uchar")]
    code = {"double": "f8", "float": "f4", "uchar": "u1"}
    for order in ("<", ">"):
        dt = np.dtype([(name, order + code[t]) for name, t in cols])
        rows = np.zeros(n, dt)
        rows["x"], rows["y"], rows["z"] = rng.normal(size=(3, n))
        for i in range(4):
            rows[f"rot_{i}"] = q[:, i]
        for i in range(3):
            rows[f"scale_{i}"] = -3.0 - i
        rows["opacity"] = 0.0
        rows["red"], rows["green"], rows["blue"] = 255, 0, 51
        path = tmp_path / f"mixed{order == '>'}.ply"
        _write_ply(path, cols, rows, "binary_little_endian" if order == "<" else "binary_big_endian")
        g = load_ply(path)
        np.testing.assert_allclose(g.means[:, 0], rows["x"], atol=1e-6)
        np.testing.assert_allclose(g.quats, q / np.linalg.norm(q, axis=1, keepdims=True), atol=1e-6)
        np.testing.assert_allclose(g.scales, np.exp([[-3.0, -4.0, -5.0]] * n), rtol=1e-6)
        np.testing.assert_allclose(g.opacities, 0.5, atol=1e-7)
        np.testing.assert_allclose(g.colors, [[1.0, 0.0, 0.2]] * n, atol=1e-6)


def test_donut_loads(shared_data):
    g = load_ply(shared_data / DONUT)
    assert len(g) == 45_624
    assert g.sh_degree == 0
    _sane(g)
    extent = g.means.max(0) - g.means.min(0)
    assert 0.1 < extent.max() < 0.5  # about 0.2 m across (README)


def test_guitar_compressed_loads(shared_data):
    g = load_ply(shared_data / GUITAR)
    assert len(g) == 90_854
    _sane(g)
    # decoded positions stay inside their chunk's bounds; read the chunk table independently
    from airvla_synth.splats.ply import read_elements

    _, data = read_elements(shared_data / GUITAR, ("chunk", "vertex"))
    chunks = data["chunk"]
    ci = np.arange(len(g)) // 256
    for axis, c in enumerate("xyz"):
        assert np.all(g.means[:, axis] >= chunks[f"min_{c}"][ci] - 1e-6)
        assert np.all(g.means[:, axis] <= chunks[f"max_{c}"][ci] + 1e-6)
    # the first vertex decoded by hand from its packed words (11-10-11 position bits)
    p = int(data["vertex"]["packed_position"][0])
    x = chunks["min_x"][0] + (chunks["max_x"][0] - chunks["min_x"][0]) * ((p >> 21) & 2047) / 2047
    z = chunks["min_z"][0] + (chunks["max_z"][0] - chunks["min_z"][0]) * (p & 2047) / 2047
    np.testing.assert_allclose(g.means[0, [0, 2]], [x, z], atol=1e-6)
    col = int(data["vertex"]["packed_color"][0])
    r = chunks["min_r"][0] + (chunks["max_r"][0] - chunks["min_r"][0]) * ((col >> 24) & 255) / 255
    np.testing.assert_allclose(g.sh[0, 0, 0], (r - 0.5) / SH_C0, atol=1e-5)
    np.testing.assert_allclose(g.opacities[0], (col & 255) / 255, atol=1e-6)
    # a real capture: most Gaussians are small next to the object's size
    extent = np.percentile(g.means, 99, axis=0) - np.percentile(g.means, 1, axis=0)
    assert np.median(g.scales.max(1)) < 0.05 * extent.max()


def _sane(g: Gaussians) -> None:
    for a in (g.means, g.quats, g.scales, g.opacities, g.sh):
        assert np.all(np.isfinite(a))
    np.testing.assert_allclose(np.linalg.norm(g.quats, axis=1), 1.0, atol=1e-5)
    assert np.all(g.scales > 0)
    assert np.all((g.opacities > 0) & (g.opacities < 1))
    colors = g.colors
    assert 0.05 < colors.mean() < 0.95


@pytest.mark.parametrize("name, direction, up", [(DONUT, (0.3, -1.0, 1.2), (0, 0, 1)),
                                                  (GUITAR, (1.0, 0.0, 0.0), (0, -1, 0))])  # the guitar is y-down
def test_shared_plys_render(shared_data, name, direction, up):
    """Both real splats render a non-empty, textured image from a camera looking at their centre."""
    from airvla_synth.render.api import render
    from airvla_synth.scene.cameras import Camera

    g = load_ply(shared_data / name)
    lo, hi = np.percentile(g.means, [2, 98], axis=0)
    centre = 0.5 * (lo + hi)
    radius = 0.5 * np.linalg.norm(hi - lo)
    eye = centre + 2.2 * radius * np.asarray(direction) / np.linalg.norm(direction)
    cam = Camera.from_fov(geo.look_at(eye, centre, up), 50.0, 64, 64)
    r = render(g, cam, backend="cpu")
    covered = r.alpha > 0.5
    assert 0.08 < covered.mean() < 0.8  # the object is in view and framed, not filling it
    assert r.rgb[covered].std() > 0.03  # textured, not a flat blob
    assert np.all(r.depth[covered] > 0.5 * radius)


# ----------------------------------------------------------------------------- bad files
@pytest.fixture
def good_ply(tmp_path):
    return save_ply(random_gaussians(50, 1), tmp_path / "good.ply")


def _raises_naming(path, *words):
    with pytest.raises(InputError) as exc:
        load_ply(path)
    text = str(exc.value)
    assert str(path) in text
    for w in words:
        assert w in text, text
    return exc.value


def test_truncated(good_ply, tmp_path):
    data = good_ply.read_bytes()
    bad = tmp_path / "truncated.ply"
    bad.write_bytes(data[:-10])
    _raises_naming(bad, "truncated")
    header_only = tmp_path / "header_cut.ply"
    header_only.write_bytes(data[:40])
    _raises_naming(header_only, "end_header")


def test_missing_xyz(tmp_path):
    cols = [("y", "float"), ("z", "float"), ("opacity", "float")]
    rows = np.zeros(3, np.dtype([(n, "<f4") for n, _ in cols]))
    path = tmp_path / "no_x.ply"
    _write_ply(path, cols, rows)
    _raises_naming(path, "vertex.x")


def test_missing_scale(tmp_path):
    g = random_gaussians(4, 0)
    data = encode_ply(g)
    path = tmp_path / "renamed.ply"
    path.write_bytes(data.replace(b"property float scale_1\n", b"property float other_1\n"))
    _raises_naming(path, "vertex.scale_1")


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite(tmp_path, value):
    g = random_gaussians(20, 0)
    data = bytearray(encode_ply(g))
    start = data.index(b"end_header\n") + len(b"end_header\n")
    rows = np.frombuffer(bytes(data[start:]), dtype="<f4").reshape(20, -1).copy()
    rows[7, 11] = value  # column 11 is scale_1 at SH degree 0 (x y z nx ny nz f_dc_0..2 opacity scale_0 ..)
    path = tmp_path / "nan.ply"
    path.write_bytes(bytes(data[:start]) + rows.tobytes())
    err = _raises_naming(path, "non-finite", "scale_1", "row 7")
    assert err.field == "vertex.scale_1"


def test_ascii_and_unknown_format(good_ply, tmp_path):
    data = good_ply.read_bytes()
    ascii_ = tmp_path / "ascii.ply"
    ascii_.write_bytes(data.replace(b"format binary_little_endian 1.0", b"format ascii 1.0"))
    _raises_naming(ascii_, "ASCII")
    odd = tmp_path / "odd.ply"
    odd.write_bytes(data.replace(b"format binary_little_endian 1.0", b"format binary_middle_endian 1.0"))
    _raises_naming(odd, "unknown PLY format")
    bad_type = tmp_path / "type.ply"
    bad_type.write_bytes(data.replace(b"property float opacity", b"property float128 opacity"))
    _raises_naming(bad_type, "unknown property type", "opacity")


def test_not_a_ply(tmp_path):
    junk = tmp_path / "junk.ply"
    junk.write_bytes(np.random.default_rng(0).bytes(2000))
    _raises_naming(junk, "not a PLY")
    text = tmp_path / "notes.ply"
    text.write_text("hello\n")
    _raises_naming(text, "not a PLY")
    _raises_naming(tmp_path / "absent.ply", "not found")


def test_compressed_bad_chunks(shared_data, tmp_path):
    data = (shared_data / GUITAR).read_bytes()
    fewer = tmp_path / "chunks.ply"
    fewer.write_bytes(data.replace(b"element chunk 355", b"element chunk 354"))
    _raises_naming(fewer, "chunk")
    cut = tmp_path / "cut.compressed.ply"
    cut.write_bytes(data[: len(data) // 2])
    _raises_naming(cut, "truncated", "vertex")


def test_bad_splat_override_leaves_no_output(tmp_path):
    """A bad PLY given as ``splat=`` raises InputError (CLI exit 2) and writes no splat.ply."""
    from airvla_synth.config import load_config
    from airvla_synth.stages.splat import scene_splat_path

    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    config = load_config("ci_tiny", [f"work_dir={tmp_path / 'work'}", f"splat={bad}"])
    with pytest.raises(InputError, match="ASCII"):
        scene_splat_path(config)
    assert not (tmp_path / "work" / "splat" / "splat.ply").exists()


# ----------------------------------------------------------------------------- compressed, made here
def _encode_compressed(g: Gaussians) -> bytes:
    """An independent SuperSplat-compressed PLY writer (the layout of PlayCanvas' splat-transform)."""
    n = len(g)
    n_chunks = -(-n // 256)
    log_s = np.log(g.scales.astype(np.float64))
    rgb = g.sh[:, 0].astype(np.float64) * SH_C0 + 0.5
    chunk_names = [f"{m}_{c}" for m in ("min", "max") for c in "xyz"] + \
        [f"{m}_scale_{c}" for m in ("min", "max") for c in "xyz"] + [f"{m}_{c}" for m in ("min", "max") for c in "rgb"]
    chunks = np.zeros(n_chunks, np.dtype([(c, "<f4") for c in chunk_names]))
    packed = np.zeros(n, np.dtype([(c, "<u4") for c in ("packed_position", "packed_rotation", "packed_scale",
                                                          "packed_color")]))

    def q(t, bits):
        return np.round(np.clip(t, 0, 1) * ((1 << bits) - 1)).astype(np.uint32)

    for k in range(n_chunks):
        s = slice(256 * k, min(n, 256 * (k + 1)))
        groups = {"": g.means[s].astype(np.float64), "scale_": log_s[s], "rgb": rgb[s]}
        t = {}
        for prefix, v in groups.items():
            lo, hi = v.min(0), v.max(0)
            axes = "rgb" if prefix == "rgb" else "xyz"
            for i, c in enumerate(axes):
                key = c if prefix == "rgb" else f"{prefix}{c}"
                chunks[f"min_{key}"][k], chunks[f"max_{key}"][k] = lo[i], hi[i]
            lo32 = np.array([chunks[f"min_{c if prefix == 'rgb' else prefix + c}"][k] for c in axes], np.float64)
            hi32 = np.array([chunks[f"max_{c if prefix == 'rgb' else prefix + c}"][k] for c in axes], np.float64)
            t[prefix] = (v - lo32) / np.where(hi32 > lo32, hi32 - lo32, 1.0)
        for name, prefix in (("packed_position", ""), ("packed_scale", "scale_")):
            tt = t[prefix]
            packed[name][s] = (q(tt[:, 0], 11) << 21) | (q(tt[:, 1], 10) << 11) | q(tt[:, 2], 11)
        alpha = g.opacities[s].astype(np.float64)
        c = t["rgb"]
        packed["packed_color"][s] = (q(c[:, 0], 8) << 24) | (q(c[:, 1], 8) << 16) | (q(c[:, 2], 8) << 8) | q(alpha, 8)
    quats = g.quats.astype(np.float64)
    largest = np.argmax(np.abs(quats), axis=1)
    quats = quats * np.sign(quats[np.arange(n), largest])[:, None]
    words = largest.astype(np.uint32) << 30
    for slot, i in enumerate(range(3)):
        others = np.array([[j for j in range(4) if j != m][i] for m in largest])
        words |= q(quats[np.arange(n), others] / np.sqrt(2) + 0.5, 10) << (20 - 10 * slot)
    packed["packed_rotation"] = words
    rest = g.sh[:, 1:, :].transpose(0, 2, 1).reshape(n, -1).astype(np.float64)
    sh = np.clip(np.floor((rest / 8.0 + 0.5) * 256), 0, 255).astype(np.uint8)
    lines = ["ply", "format binary_little_endian 1.0", f"element chunk {n_chunks}"]
    lines += [f"property float {c}" for c in chunk_names]
    lines += [f"element vertex {n}"] + [f"property uint {c}" for c in packed.dtype.names]
    lines += [f"element sh {n}"] + [f"property uchar f_rest_{i}" for i in range(rest.shape[1])] + ["end_header"]
    return ("\n".join(lines) + "\n").encode() + chunks.tobytes() + packed.tobytes() + sh.tobytes()


def test_compressed_decoder_against_an_independent_encoder(tmp_path):
    g = random_gaussians(600, 1, seed=5)  # three chunks, the last one partial
    g.sh[:, 1:] = np.clip(g.sh[:, 1:], -3.9, 3.9)
    g.sh[:, 0] = np.clip(g.sh[:, 0], -1.7, 1.7)  # colours inside [0, 1]
    path = tmp_path / "made.compressed.ply"
    path.write_bytes(_encode_compressed(g))
    back = load_ply(path)
    assert len(back) == 600 and back.sh_degree == 1
    extent = g.means.max(0) - g.means.min(0)
    assert np.all(np.abs(back.means - g.means) <= extent / 1023 + 1e-6)
    angle = geo.quat_angle_between(back.quats, g.quats)
    assert angle.max() < 0.01  # 10-bit smallest three
    log_range = np.log(g.scales.max(0) / g.scales.min(0))
    assert np.all(np.abs(np.log(back.scales / g.scales)) <= log_range / 1023 + 1e-6)
    assert np.all(np.abs(back.opacities - g.opacities) <= 0.5 / 255 + 1e-6)
    rgb_range = np.ptp(g.sh[:, 0] * SH_C0, axis=0)
    assert np.all(np.abs(back.sh[:, 0] - g.sh[:, 0]) * SH_C0 <= rgb_range / 255 + 1e-5)
    assert np.all(np.abs(back.sh[:, 1:] - g.sh[:, 1:]) <= 8.0 / 256 + 1e-6)
