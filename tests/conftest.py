"""Shared fixtures. The ci_tiny pipeline runs once per test session, stage by stage, into
one work folder; a test asks for the stage it needs and gets the folder (stages skip work
whose inputs are unchanged, so asking twice costs nothing). Tests are grouped in folders that
mirror the package (tests/render for airvla_synth/render, ...); helpers they share live here."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


def _run_cli(*argv: str) -> int:
    from airvla_synth.cli import main

    return main(list(argv))


@pytest.fixture(scope="session")
def run_cli():
    """``run_cli(*argv) -> exit status``: the ``airvla-synth`` command line, in-process."""
    return _run_cli


def _stage(work: Path, stage: str) -> Path:
    rc = _run_cli(stage, "--config", "ci_tiny", f"work_dir={work}")
    assert rc == 0, f"airvla-synth {stage} failed with exit status {rc}"
    return work


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real test data next to the repository (splats, the fox capture). Missing: a skip on a
    developer's machine, a failure in CI (``CI=true``), where the data must be there."""
    if not SHARED_DATA.is_dir():
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"shared test data not found at {SHARED_DATA} (CI=true: the data must be present)")
        pytest.skip(f"shared test data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def ci_tiny_work(tmp_path_factory) -> Path:
    """The session's ci_tiny work folder (empty until a stage fixture runs)."""
    return tmp_path_factory.mktemp("ci_tiny_work")


@pytest.fixture(scope="session")
def ci_tiny_capture(ci_tiny_work) -> Path:
    return _stage(ci_tiny_work, "capture")


@pytest.fixture(scope="session")
def ci_tiny_colmap(ci_tiny_capture) -> Path:
    return _stage(ci_tiny_capture, "colmap")


@pytest.fixture(scope="session")
def ci_tiny_splat(ci_tiny_colmap) -> Path:
    return _stage(ci_tiny_colmap, "train")


@pytest.fixture(scope="session")
def ci_tiny_trajectories(ci_tiny_work) -> Path:
    return _stage(ci_tiny_work, "trajectories")


@pytest.fixture(scope="session")
def ci_tiny_run(ci_tiny_splat, ci_tiny_trajectories) -> Path:
    """The whole ci_tiny pipeline (``airvla-synth run``), dataset included."""
    return _stage(ci_tiny_splat, "run")


@pytest.fixture(scope="session")
def ci_tiny_config(ci_tiny_run):
    """The config of the session's ci_tiny run (its work folder)."""
    from airvla_synth.config import load_config

    return load_config("ci_tiny", [f"work_dir={ci_tiny_run}"])


@pytest.fixture(scope="session")
def seed_work_dir():
    """``seed_work_dir(src, dst) -> overrides``: a fresh work dir that reuses ``src``'s splat, gripper
    library and trajectories (stage outputs with matching stamps) so that only the episodes stage runs."""

    def seed(src: Path, dst: Path) -> list[str]:
        dst.mkdir(parents=True, exist_ok=True)
        for name in ("gripper_library", "trajectories"):
            if (src / name).is_dir():
                shutil.copytree(src / name, dst / name)
        return [f"work_dir={dst}", f"splat={src / 'splat' / 'splat.ply'}"]

    return seed


TELEOP_NAMES = ("x", "y", "z", "roll", "pitch", "yaw", "gripper")
TELEOP_CAMERAS = ("observation.images.cam_front", "observation.images.cam_wrist", "observation.images.cam_room")


def write_teleop_dataset(root: Path, meaning: str, height: int = 24, width: int = 32, episodes: int = 2,
                         frames: int = 30, names=TELEOP_NAMES, cameras=TELEOP_CAMERAS, fps: int = 10,
                         robot_type: str = "starling_gripper", noise: float = 0.01) -> Path:
    """A "real" teleoperation dataset written with LeRobot's own ``LeRobotDataset.create`` (not the package's
    writer), in a layout unlike the package's: state = x, y, z, roll, pitch, yaw, gripper of a smooth flight,
    action = the next state (``meaning`` "absolute") or the next state minus the state ("delta"), plus
    Gaussian noise of ``noise`` on the motion dimensions (a setpoint is not where the vehicle got to); the
    gripper action is the next gripper state (absolute) or a +-1 command (delta)."""
    import numpy as np
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    video = {"dtype": "video", "shape": (height, width, 3), "names": ["height", "width", "channels"]}
    features = {**{k: dict(video) for k in cameras},
                "observation.state": {"dtype": "float32", "shape": (len(names),), "names": list(names)},
                "action": {"dtype": "float32", "shape": (len(names),), "names": list(names)}}
    ds = LeRobotDataset.create(repo_id="lab/teleop", fps=fps, features=features, root=root, robot_type=robot_type,
                               use_videos=True, rgb_encoder=RGBEncoderConfig(vcodec="libsvtav1", crf=40, g=2))
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:height, 0:width]
    for e in range(episodes):
        t = np.arange(frames + 1) / fps
        s = np.stack([np.cos(0.5 * t) + e, np.sin(0.5 * t), 1 + 0.1 * t, 0.05 * np.sin(t), 0.04 * np.cos(t),
                      np.mod(0.8 * t + 2.5 + np.pi, 2 * np.pi) - np.pi, np.where(t < 1.5, 1.0, 0.0)], axis=1)
        for k in range(frames):
            a = s[k + 1].copy() if meaning == "absolute" else s[k + 1] - s[k]
            a[:6] += rng.normal(0.0, noise, 6)
            if meaning == "absolute":
                a[5] = np.mod(a[5] + np.pi, 2 * np.pi) - np.pi
            else:
                a[6] = 1.0 if s[k + 1, 6] < 0.5 else -1.0
            img = np.stack([(xx * 255 // width), (yy * 255 // height), np.full_like(xx, 20 * k % 255)], -1)
            frame = {key: img.astype(np.uint8) for key in cameras}
            frame.update({"observation.state": s[k].astype(np.float32), "action": a.astype(np.float32),
                          "task": "pick up the penguin"})
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root


@pytest.fixture(scope="session")
def teleop_dataset():
    """``teleop_dataset(root, meaning, **options) -> root``: `write_teleop_dataset`."""
    return write_teleop_dataset


# ----------------------------------------------------------------------------- the env without a run
FRONT, WRIST = "observation.images.cam_front", "observation.images.cam_wrist"
"""The two cameras of `matched_datasets`."""


def drawn_library(res: int = 32):
    """A `GripperLibrary` of three appearances with distinct masks and colours (wider with the aperture)."""
    from airvla_synth.compositing.library import GripperLibrary

    aps = np.array([0.0, 0.5, 1.0])
    patches = np.zeros((3, res, res, 3), np.uint8)
    masks = np.zeros((3, res, res), np.float32)
    for k, a in enumerate(aps):
        patches[k] = (40 + 80 * k, 200 - 60 * k, 90)
        half = 3 + int(6 * a)
        masks[k, res // 2:, res // 2 - half:res // 2 + half] = 1.0
    return GripperLibrary(aps, patches, masks)


@pytest.fixture(scope="session")
def drawn_gripper_library():
    """`drawn_library()`: a `GripperLibrary` of three appearances with distinct masks and colours."""
    return drawn_library()


def pattern_frames(n: int, seed: int, res: int = 64) -> dict[str, np.ndarray]:
    """Smooth, distinct per-camera uint8 images [n, res, res, 3] (a moving gradient and a bright square)
    that survive lossy video, one array per default camera."""
    from airvla_synth.scene.cameras import CAMERA_NAMES

    yy, xx = np.mgrid[0:res, 0:res] / res
    out = {}
    for c_i, cam in enumerate(CAMERA_NAMES):
        frames = np.empty((n, res, res, 3), np.uint8)
        for k in range(n):
            img = np.stack([xx, yy, 0.5 + 0.5 * np.sin(2 * np.pi * (xx + k / n + c_i / 3 + seed))], axis=-1)
            img = img * 0.8 + 0.1
            s = 8 + (k % 40)
            img[s:s + 12, s:s + 12] = [0.9, 0.2 * c_i, 0.1]
            frames[k] = np.clip(img * 255, 0, 255).astype(np.uint8)
        out[cam] = frames
    return out


def assert_decoded_frame(got: np.ndarray, frames: np.ndarray, k: int, tol: float = 4.0, what: str = "") -> float:
    """A decoded frame ``got`` ([H, W, 3], 0..255, any dtype) is frame ``k`` of the source ``frames`` (uint8
    [F, H, W, 3]): its mean absolute error to it is under ``tol`` (/255) and smaller than to each neighbour
    ``k - 1``, ``k + 1``, so a decode off by one frame fails (neighbouring frames of `pattern_frames` differ by
    2-4 / 255 on average: within a codec tolerance alone). Returns the error to frame ``k``."""
    got = np.asarray(got, dtype=float)
    errors = {j: float(np.abs(got - frames[j].astype(float)).mean()) for j in (k - 1, k, k + 1)
              if 0 <= j < len(frames)}
    assert errors[k] < tol, f"{what} frame {k}: mean error {errors[k]:.2f}/255 >= {tol}"
    for j, e in errors.items():
        assert j == k or errors[k] < e, f"{what} decoded frame {k} is closer to source frame {j}: {errors}"
    return errors[k]


@pytest.fixture(scope="session")
def video_frames():
    """``video_frames(n, seed, res=64)`` -> `pattern_frames`."""
    return pattern_frames


@pytest.fixture(scope="session")
def room_assets():
    """`SimAssets` of the ci_tiny spec, its procedural room splat and `drawn_library`: what the env renders from,
    without a run."""
    from airvla_synth.scene.spec import load_scene
    from airvla_synth.sim.assets import SimAssets
    from airvla_synth.splats.procedural import build_room_splat

    spec = load_scene("ci_tiny")
    return SimAssets(spec, build_room_splat(spec), drawn_library())


@pytest.fixture(scope="session")
def room_work_dir(tmp_path_factory, room_assets) -> Path:
    """A ci_tiny work folder holding `room_assets`' splat and library where a run leaves them
    (`stages.sim_assets.run_artifact_paths`)."""
    from airvla_synth.compositing.library import save_library
    from airvla_synth.config import load_config
    from airvla_synth.splats.ply import save_ply
    from airvla_synth.stages.sim_assets import run_artifact_paths

    work = tmp_path_factory.mktemp("room_work")
    splat, library = run_artifact_paths(load_config("ci_tiny", [f"work_dir={work}"]))
    splat.parent.mkdir(parents=True)
    save_ply(room_assets.gaussians, splat)
    save_library(room_assets.library, library.parent, previews=False)
    return work


@pytest.fixture(scope="session")
def matched_datasets(tmp_path_factory) -> dict[str, Path]:
    """Two "real" datasets (`write_teleop_dataset`) with state / action x, y, z, roll, pitch, yaw, gripper, two
    cameras of different non-square sizes (front 40 x 24, wrist 32 x 20) and no external one; "absolute" and
    "delta" actions; the absolute one's gripper reads 0.2 (closed) .. 0.8 (open) in the state and 0 .. 100 in
    the action (its stats)."""
    root = tmp_path_factory.mktemp("matched")
    out = {}
    for meaning in ("absolute", "delta"):
        path = write_teleop_dataset(root / meaning, meaning, height=24, width=40, episodes=1, frames=12,
                                    cameras=(FRONT, WRIST))
        info_path = path / "meta" / "info.json"
        info = json.loads(info_path.read_text())
        info["features"][WRIST]["shape"] = [20, 32, 3]  # the wrist camera is smaller than the front one
        info_path.write_text(json.dumps(info))
        if meaning == "absolute":
            stats_path = path / "meta" / "stats.json"
            stats = json.loads(stats_path.read_text())
            stats["observation.state"]["min"][6], stats["observation.state"]["max"][6] = 0.2, 0.8
            stats["action"]["min"][6], stats["action"]["max"][6] = 0.0, 100.0
            stats_path.write_text(json.dumps(stats))
        out[meaning] = path
    return out


@pytest.fixture(scope="session")
def match_overrides(matched_datasets):
    """``match_overrides(meaning) -> [key=value]``: match `matched_datasets`' ``meaning`` one, the rig's forward and
    downward cameras on its two, the external one left out."""
    def overrides(meaning: str) -> list[str]:
        return [f"export.match={matched_datasets[meaning]}", f"export.cameras.forward={FRONT}",
                f"export.cameras.downward={WRIST}", "export.cameras.external=null"]

    return overrides


BATCH_RUN_TIMEOUT_S = 400


def _start_run(overrides: list[str], log: Path, *flags: str) -> subprocess.Popen:
    """``airvla-synth run --config ci_tiny`` in a process (and session) of its own, output appended to ``log``."""
    env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE", HF_HUB_OFFLINE="1")
    cmd = [sys.executable, "-m", "airvla_synth.cli", "run", "--config", "ci_tiny", *overrides, "--no-report", *flags]
    return subprocess.Popen(cmd, stdout=open(log, "ab"), stderr=subprocess.STDOUT, env=env, start_new_session=True)


def _wait_for(proc: subprocess.Popen, cond, what: str, log: Path):
    """``cond()``'s first truthy value, polled while ``proc`` runs (a failure if it ends or time runs out first)."""
    deadline = time.monotonic() + BATCH_RUN_TIMEOUT_S
    while time.monotonic() < deadline:
        found = cond()
        if found:
            return found
        if proc.poll() is not None:
            pytest.fail(f"run ended (rc {proc.returncode}) before {what}:\n{log.read_text()[-3000:]}")
        time.sleep(0.02)
    proc.kill()
    pytest.fail(f"timed out waiting for {what}")


def _kill_all(proc: subprocess.Popen) -> None:
    """SIGKILL the driver and its workers (its whole session), as a crash or an OOM kill would."""
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def _journal(work: Path) -> dict[int, dict]:
    out = {}
    for p in (work / "batch" / "journal").glob("attempt_*.json"):
        entry = json.loads(p.read_text())
        out[entry["attempt_index"]] = entry
    return out


def _check_consistent(work: Path) -> None:
    """What a killed run may leave: journal entries only for complete shards, no half dataset."""
    from airvla_synth.export.lerobot import is_complete_dataset

    for k, entry in _journal(work).items():
        if entry["status"] == "accepted":
            assert is_complete_dataset(work / "batch" / "shards" / entry["shard"]), f"attempt {k}"
    if (work / "dataset").exists():
        assert is_complete_dataset(work / "dataset")


@pytest.fixture(scope="session")
def batch_runs():
    """Helpers of the kill-and-resume tests: ``start_run(overrides, log, *flags) -> Popen``,
    ``wait_for(proc, cond, what, log)``, ``kill_all(proc)``, ``journal(work) -> {attempt: entry}``,
    ``check_consistent(work)``, ``timeout_s``."""
    return SimpleNamespace(start_run=_start_run, wait_for=_wait_for, kill_all=_kill_all, journal=_journal,
                           check_consistent=_check_consistent, timeout_s=BATCH_RUN_TIMEOUT_S)
