"""Matching another dataset's schema (``export.match``): the name vocabulary, W x H resolutions and
non-square intrinsics, roll / pitch / yaw of the flown attitude, delta and absolute actions, the
inference of the action meaning from a dataset's own data, the errors that name what does not map,
and the schema differences that keep two datasets from merging (``airvla-synth merge``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from airvla_synth import geometry as geo
from airvla_synth.config import COMMAND_LINE, load_config
from airvla_synth.errors import InputError
from airvla_synth.export import schema
from airvla_synth.export.action_meaning import infer_action_meaning
from airvla_synth.export.dataset_info import DatasetInfo, schema_differences
from airvla_synth.export.lerobot import EpisodeData, write_shard
from airvla_synth.export.names import map_names, quantity_of
from airvla_synth.scene.cameras import CAMERA_NAMES, CameraRig, ImageSize
from airvla_synth.scene.spec import load_scene

CAMS = {"forward": "observation.images.cam_front", "downward": "observation.images.cam_wrist",
        "external": "observation.images.cam_room"}
CAMERA_OVERRIDES = [f"export.cameras.{c}={k}" for c, k in CAMS.items()]


@pytest.fixture(scope="module")
def teleop(tmp_path_factory, teleop_dataset):
    """Two small "real" datasets written with LeRobot's API: absolute and delta actions."""
    root = tmp_path_factory.mktemp("teleop")
    return {m: teleop_dataset(root / m, m) for m in ("absolute", "delta")}


def _matched(root, *overrides):
    return load_config("ci_tiny", [f"export.match={root}", *CAMERA_OVERRIDES, *overrides])


def test_vocabulary_maps_names_and_says_which_it_cannot():
    assert [quantity_of(n) for n in ("X", "dyaw", "delta_z", "d_roll", "Heading", "pad_3", "padding",
                                     "gripper_command", "aperture", "pitch")] == \
        ["x", "yaw", "z", "roll", "yaw", "pad", "pad", "gripper", "gripper", "pitch"]
    assert quantity_of("my_yaw") is None and quantity_of("my_yaw", {"my_yaw": "yaw"}) == "yaw"
    assert map_names(schema.STATE_NAMES, {}, "s", None, "f") == schema.DEFAULT_QUANTITIES
    with pytest.raises(InputError) as exc:
        map_names(["x", "y", "alt", "my_yaw", "gripper"], {}, "observation.state", "info.json", "features")
    assert "['alt', 'my_yaw']" in str(exc.value) and "export.names" in str(exc.value)
    with pytest.raises(InputError, match="same quantity"):
        map_names(["yaw", "heading"], {}, "observation.state", None, "features")
    with pytest.raises(InputError, match="export.names.my_yaw"):
        load_config("ci_tiny", ["export.names={my_yaw: azimuth}"])


def test_resolution_w_x_h_and_non_square_intrinsics():
    cfg = load_config("ci_tiny", ["resolution=96x72"])
    assert cfg.image_size == ImageSize(96, 72) and cfg.image_size.shape == (72, 96, 3)
    assert load_config("ci_tiny", ["resolution=96 x 72"]).resolution == "96x72"
    assert load_config("ci_tiny", ["resolution=64x64"]).resolution == 64  # square: N, as before
    assert load_config("ci_tiny").image_size == ImageSize(64, 64)
    for bad, words in (("abc", "integer"), ("96x8", ">= 16"), ("96x72x3", "W x H")):
        with pytest.raises(InputError, match=words) as exc:
            load_config("ci_tiny", [f"resolution={bad}"])
        assert exc.value.field == "resolution"
    rig = CameraRig.from_spec(load_scene("ci_tiny").cameras)
    cam = rig.camera("forward", np.eye(4), ImageSize(96, 72))
    hfov = np.deg2rad(rig.hfov_deg["forward"])
    # square pixels; the horizontal field of view spans the width, the vertical one follows from the aspect
    assert cam.fx == cam.fy and (cam.width, cam.height, cam.cx, cam.cy) == (96, 72, 48.0, 36.0)
    np.testing.assert_allclose(2 * np.arctan(48.0 / cam.fx), hfov, rtol=1e-12)
    np.testing.assert_allclose(2 * np.arctan(36.0 / cam.fy), 2 * np.arctan(0.75 * np.tan(hfov / 2)), rtol=1e-12)
    # a point at the image's top-left corner direction projects there
    corner = cam.T_WC[:3, :3] @ np.array([-np.tan(hfov / 2), -0.75 * np.tan(hfov / 2), 1.0]) + cam.position
    np.testing.assert_allclose(cam.project(corner[None])[0][0], [0.0, 0.0], atol=1e-9)


def test_euler_angles_invert_the_zyx_composition():
    rng = np.random.default_rng(1)
    roll, pitch, yaw = rng.uniform(-3, 3, 50), rng.uniform(-1.5, 1.5, 50), rng.uniform(-3, 3, 50)
    q = geo.quat_from_euler_zyx(roll, pitch, yaw)
    got = geo.euler_zyx_from_quat(q)
    for a, b in zip(got, (roll, pitch, yaw), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-9)


def _flight(n: int = 40):
    """Frames of a climbing turn with roll and pitch: p [n, 3], q [n, 4], roll, pitch, yaw [n]."""
    t = np.arange(n) / 10
    p = np.stack([np.cos(0.5 * t), np.sin(0.5 * t), 1.0 + 0.1 * t], axis=1)
    roll, pitch, yaw = 0.2 * np.sin(t), 0.1 * np.cos(t), np.mod(1.3 * t + 2.9 + np.pi, 2 * np.pi) - np.pi
    q = np.stack([np.cos(yaw / 2) * np.cos(pitch / 2) * np.cos(roll / 2) + np.sin(yaw / 2) * np.sin(pitch / 2)
                  * np.sin(roll / 2),
                  np.cos(yaw / 2) * np.cos(pitch / 2) * np.sin(roll / 2) - np.sin(yaw / 2) * np.sin(pitch / 2)
                  * np.cos(roll / 2),
                  np.cos(yaw / 2) * np.sin(pitch / 2) * np.cos(roll / 2) + np.sin(yaw / 2) * np.cos(pitch / 2)
                  * np.sin(roll / 2),
                  np.sin(yaw / 2) * np.cos(pitch / 2) * np.cos(roll / 2) - np.cos(yaw / 2) * np.sin(pitch / 2)
                  * np.sin(roll / 2)], axis=1)  # Rz(yaw) Ry(pitch) Rx(roll), written out
    aperture = np.clip(1.0 - 0.5 * t, 0.0, 1.0)
    command = np.where(t > 1.0, 1.0, -1.0)
    return p, q, roll, pitch, yaw, aperture, command


def test_matched_layout_puts_each_quantity_in_its_slot(teleop):
    cfg = _matched(teleop["absolute"])
    layout = schema.dataset_schema(cfg.export)
    assert layout.state.names == ("x", "y", "z", "roll", "pitch", "yaw", "gripper")
    assert layout.action_meaning == "absolute" and "inferred" in layout.meaning_note
    p, q, roll, pitch, yaw, aperture, command = _flight()
    s, a = layout.state_and_action(p, q, aperture, command)
    assert s.dtype == np.float32 and s.shape == (40, 7)
    np.testing.assert_allclose(s[:, :3], p, atol=1e-6)
    np.testing.assert_allclose(s[:, 3], roll, atol=1e-6)
    np.testing.assert_allclose(s[:, 4], pitch, atol=1e-6)
    np.testing.assert_allclose(np.cos(s[:, 5] - yaw), 1.0, atol=1e-10)  # yaw in the yaw slot, (-pi, pi]
    assert np.all(s[:, 5] > -np.pi) and np.all(s[:, 5] <= np.pi) and np.any(np.abs(np.diff(s[:, 5])) > np.pi)
    # the teleop gripper state spans [0, 1] (open, then closed): the aperture as it is
    np.testing.assert_allclose(s[:, 6], aperture, atol=1e-7)
    # absolute: every action is the next frame's state (the setpoint), the last holds its own
    np.testing.assert_array_equal(a[:-1], s[1:])
    np.testing.assert_array_equal(a[-1], s[-1])
    # the same flight under the delta meaning: next state - state, angles wrapped, the gripper command
    delta = schema.dataset_schema(_matched(teleop["delta"]).export)
    assert delta.action_meaning == "delta"
    s2, a2 = delta.state_and_action(p, q, aperture, command)
    np.testing.assert_array_equal(s2, s)
    miss = s2[:-1, :6].astype(np.float64) + a2[:-1, :6] - s2[1:, :6]
    miss[:, 3:] = geo.wrap_angle(miss[:, 3:])
    np.testing.assert_allclose(miss, 0.0, atol=2e-6)
    np.testing.assert_array_equal(a2[-1, :6], 0.0)
    np.testing.assert_array_equal(a2[:, 6], command)  # the teleop delta gripper is a +-1 command


def test_gripper_values_land_in_the_matched_ranges(tmp_path, teleop_dataset):
    # a dataset whose gripper reads 0.2 (closed) .. 0.8 (open) in the state and 0 .. 100 in the action
    root = teleop_dataset(tmp_path / "ranged", "absolute", episodes=1)
    stats_path = root / "meta" / "stats.json"
    stats = json.loads(stats_path.read_text())
    stats["observation.state"]["min"][6], stats["observation.state"]["max"][6] = 0.2, 0.8
    stats["action"]["min"][6], stats["action"]["max"][6] = 0.0, 100.0
    stats_path.write_text(json.dumps(stats))
    layout = schema.dataset_schema(_matched(root).export)
    assert layout.state.gripper_range == (0.2, 0.8) and layout.action.gripper_range == (0.0, 100.0)
    p, q, _, _, _, aperture, command = _flight()
    s, a = layout.state_and_action(p, q, aperture, command)
    np.testing.assert_allclose(s[:, 6], 0.2 + 0.6 * aperture, atol=1e-6)
    np.testing.assert_allclose(a[:-1, 6], 100.0 * aperture[1:], atol=1e-4)


def test_inference_picks_the_meaning_each_dataset_was_made_with(teleop):
    margins = {}
    for made in ("absolute", "delta"):
        layout = schema.dataset_schema(_matched(teleop[made]).export)
        inf = layout.inference
        assert layout.action_meaning == inf.meaning == made
        assert layout.meaning_note.startswith(f"inferred: actions fit {made}")
        assert inf.steps == 2 * 29 and inf.quantities == ("x", "y", "z", "roll", "pitch", "yaw")
        assert inf.ratio > 20, inf.describe()
        margins[made] = inf.ratio
        # a meaning given in the config wins, and the report still says what the data fit
        other = "delta" if made == "absolute" else "absolute"
        given = schema.dataset_schema(_matched(teleop[made], f"export.action={other}").export)
        assert given.action_meaning == other and f"actions fit {made}" in given.meaning_note
    # data that fit neither meaning better do not decide: auto refuses, naming export.action
    rng = np.random.default_rng(0)
    s, a = rng.normal(size=(100, 3)), rng.normal(size=(100, 3))
    inf = infer_action_meaning(s, a, np.zeros(100, int), ("x", "y", "z"), ("x", "y", "z"))
    assert inf.meaning is None and "do not decide" in inf.describe()


def test_match_takes_fps_size_codec_and_robot_type(teleop, tmp_path, teleop_dataset):
    cfg = _matched(teleop["absolute"])
    assert cfg.image_size == ImageSize(32, 24) and cfg.fps == 10
    assert cfg.export.robot_type == "starling_gripper" and cfg.export.vcodec == "libsvtav1"
    assert cfg.export.pix_fmt == "yuv420p"
    err = _error(teleop["absolute"], "resolution=64")
    assert err.path.name == COMMAND_LINE and err.field == "resolution" and "24" in str(err)
    h264 = tmp_path / "h264"
    teleop_dataset(h264, "absolute", episodes=1, fps=15)
    info = json.loads((h264 / "meta" / "info.json").read_text())
    for f in info["features"].values():
        if f["dtype"] == "video":
            f["info"]["video.codec"] = "h264"
    (h264 / "meta" / "info.json").write_text(json.dumps(info))
    err = _error(h264)
    assert err.field == "fps" and "control_hz" in str(err)  # 15 fps does not divide 50 Hz control
    cfg = _matched(h264, "control_hz=30")
    assert cfg.fps == 15 and cfg.export.vcodec == "h264"


def _error(root, *overrides) -> InputError:
    with pytest.raises(InputError) as exc:
        _matched(root, *overrides)
    return exc.value


def test_what_does_not_map_is_named(teleop, tmp_path, teleop_dataset):
    root = teleop["absolute"]
    err = _error_plain(root)
    assert err.field == "export.cameras" and str(err.path).endswith("info.json")
    for key in CAMS.values():
        assert key in str(err)  # the dataset keys no camera is mapped to
    assert "forward -> observation.images.forward" in str(err)  # the cameras mapped to keys it lacks
    partial = _error_plain(root, f"export.cameras.forward={CAMS['forward']}",
                           f"export.cameras.downward={CAMS['downward']}", "export.cameras.external=null")
    assert "['observation.images.cam_room']" in str(partial) and "->" not in str(partial)
    odd = teleop_dataset(tmp_path / "odd", "absolute", episodes=1,
                         names=("x", "y", "alt", "roll", "pitch", "my_yaw", "grip"))
    err = _error(odd)
    assert "['alt', 'my_yaw']" in str(err) and err.field == "features.observation.state.names"
    layout = schema.dataset_schema(_matched(odd, "export.names={alt: z, my_yaw: yaw}").export)
    assert layout.state.quantities == ("x", "y", "z", "roll", "pitch", "yaw", "gripper")
    with pytest.raises(InputError, match="meta/info.json not found"):
        load_config("ci_tiny", [f"export.match={tmp_path / 'nothing'}"])


def _error_plain(root, *overrides) -> InputError:
    with pytest.raises(InputError) as exc:
        load_config("ci_tiny", [f"export.match={root}", *overrides])
    return exc.value


def _info(**features) -> DatasetInfo:
    return DatasetInfo(root=Path("/a"), fps=10, robot_type="r", total_episodes=1, features=features)


def test_schema_differences_list_each_one_as_lerobot_compares_them():
    from lerobot.datasets.feature_utils import features_equal_for_merge

    video = {"dtype": "video", "shape": [24, 32, 3], "names": ["height", "width", "channels"],
             "info": {"video.codec": "av1", "video.pix_fmt": "yuv420p", "video.crf": 30, "video.g": 2}}
    state = {"dtype": "float32", "shape": [7], "names": list("abcdefg")}
    base = _info(cam=video, state=state)
    same = _info(cam={**video, "info": {**video["info"], "video.crf": 20, "video.g": 4}}, state=state)
    assert schema_differences(base, same) == [] and features_equal_for_merge(base.features, same.features)
    cases = {
        "fps": (DatasetInfo(base.root, 30, "r", 1, base.features), "fps: 10 vs 30"),
        "robot": (DatasetInfo(base.root, 10, "other", 1, base.features), "robot_type: 'r' vs 'other'"),
        "key": (_info(cam2=video, state=state), "cam: only in"),
        "dtype": (_info(cam=video, state={**state, "dtype": "float64"}), "state dtype: float32 vs float64"),
        "shape": (_info(cam={**video, "shape": [24, 48, 3]}, state=state), "cam shape: [24, 32, 3] vs [24, 48, 3]"),
        "names": (_info(cam=video, state={**state, "names": list("abcdegf")}), "state names"),
        "codec": (_info(cam={**video, "info": {**video["info"], "video.codec": "h264"}}, state=state),
                  "cam codec: 'av1' vs 'h264'"),
    }
    for name, (other, words) in cases.items():
        diffs = schema_differences(base, other)
        assert any(words in d for d in diffs), (name, diffs)
        if name not in ("fps", "robot"):
            assert not features_equal_for_merge(base.features, other.features), name


def test_merge_refuses_different_schemas_listing_each(teleop, tmp_path, run_cli, capsys):
    cfg = load_config("ci_tiny")
    n = 52
    images = {c: np.zeros((n, 64, 64, 3), np.uint8) for c in CAMERA_NAMES}
    p, q, _, _, _, aperture, command = _flight(n)
    s, a = schema.state_and_action(p, q, aperture, command)
    synth = write_shard(tmp_path / "synth", [EpisodeData(images, s, a, "fly")], cfg.export, 64, cfg.fps)
    out = tmp_path / "merged"
    assert run_cli("merge", str(teleop["absolute"]), str(synth), "-o", str(out)) == 2
    err = capsys.readouterr().err
    for words in ("robot_type: 'starling_gripper' vs 'airvla_quadrotor_gripper'",
                  "observation.images.cam_front: only in", "observation.images.forward: only in",
                  "observation.state names: ['x', 'y', 'z', 'roll', 'pitch', 'yaw', 'gripper'] vs ['x', 'y', 'z', "
                  "'yaw', 'pad_0', 'pad_1', 'gripper_aperture']", "action names"):
        assert words in err, err
    assert not out.exists() and not list(tmp_path.glob(".merged*"))


def test_a_camera_left_out_is_not_written(tmp_path):
    from airvla_synth.export.lerobot import decode_episode_frames, open_dataset

    cfg = load_config("ci_tiny", ["export.cameras.external=null", "export.cameras.forward=front", "resolution=48x32"])
    layout = schema.dataset_schema(cfg.export, cfg.image_size)
    assert layout.keys.images == {"forward": "front", "downward": "observation.images.downward"}
    n = 50
    images = {c: np.full((n, 32, 48, 3), 40 * i, np.uint8) for i, c in enumerate(CAMERA_NAMES)}
    p, q, _, _, _, aperture, command = _flight(n)
    s, a = layout.state_and_action(p, q, aperture, command)
    root = write_shard(tmp_path / "two", [EpisodeData(images, s, a, "fly")], cfg.export, cfg.resolution, cfg.fps)
    ds = open_dataset(root)
    assert ds.meta.video_keys == ["front", "observation.images.downward"]
    assert tuple(ds[0]["front"].shape) == (3, 32, 48)
    decoded, _ = decode_episode_frames(root, cfg.export, 0, max_frames=2)
    assert set(decoded) == {"forward", "downward"} and decoded["forward"].shape[1:] == (32, 48, 3)
