"""``docs/guide.md`` run as written, so that it cannot go stale.

The guide's fenced ``bash`` blocks are extracted in order and each is run with ``bash -euo pipefail`` in the
repository root (``airvla-synth`` = ``python -m airvla_synth.cli`` of this checkout; ``lerobot-train`` and
``lerobot-eval`` from the venv), after replacing the guide's placeholders (its table at the top) with the
test's folders. Blocks whose first line is ``# needs a GPU`` are the only ones skipped.

The room is ``ci_tiny``'s procedural room treated as a real one: its simulated walk-through (``airvla-synth
capture``, 64 frames at 160 x 120) is turned into a user's capture folder (the frames, a 120 Hz mocap stream
with ``images.csv`` time stamps, ``camera.json``) and is, with its mocap, the only input. Where the guide says
"your ...", the test writes it: two hand-flown-like seed flights through the gate (mocap CSVs in
``flights/``), a small teleoperation dataset (LeRobot's own ``LeRobotDataset.create``; keys, robot type and
dimension names unlike the package's, 64 x 64 images, delta actions) and, for the nerfstudio import of step
5b, a "splatfacto export": the splat trained in step 5a moved into a random normalized frame with its
``dataparser_transforms.json``. The one step a human does by hand, filling in ``scene.yaml``'s TODOs, the
test does by writing the true values of ``ci_tiny``'s spec (and its external camera: "where your room
camera is"). The sizes are the guide's own "quick first try" values.

Afterwards the outputs are read back: the metric alignment, the scene check's verdict, the imported splat
against the trained one (the transform applied by the test's own arithmetic), the seed flights' gate
crossings against where the test flew them, the dataset's features against the teleop dataset's, the
merged training set through ``LeRobotDataset``, the checkpoint, and the evaluations.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.interpolate import make_interp_spline
from scipy.spatial.transform import Rotation, Slerp

from airvla_synth.cli import COMMANDS
from airvla_synth.config import load_config
from airvla_synth.export.dataset_info import DatasetInfo, schema_differences
from airvla_synth.export.lerobot import open_dataset, read_synthesis_table
from airvla_synth.scene.spec import load_scene
from airvla_synth.splats.gaussians import Gaussians
from airvla_synth.splats.ply import load_ply, save_ply

REPO = Path(__file__).resolve().parents[1]
GUIDE = REPO / "docs" / "guide.md"
SKIP_MARKER = "# needs a GPU"
"""The first line of a block the test does not run (and the only blocks it skips)."""
TRUE_SCENE = "ci_tiny"
"""The procedural room filmed, and the truth written into the scene spec's TODOs."""
CAPTURE_OVERRIDES = ("walkthrough.frames=64", "walkthrough.resolution=160x120")
MOCAP_HZ = 120.0
TELEOP_SIZE = 64
TELEOP_CAMERAS = ("observation.images.front", "observation.images.wrist", "observation.images.room")
"""The teleop dataset's image keys: those step 8 of the guide maps the rig cameras to."""
TELEOP_NAMES = ("x", "y", "z", "yaw", "pad_0", "pad_1", "gripper")
SEED_CROSSINGS = ((0.12, 0.05), (-0.10, -0.05))
"""(lateral, vertical) offsets from the gate opening's centre where the two seed flights cross it, m."""
BLOCK_TIMEOUT_S = 1200


@dataclass(frozen=True)
class Block:
    line: int
    """The line of the opening fence in the guide."""
    code: str

    @property
    def skipped(self) -> bool:
        return self.code.lstrip().startswith(SKIP_MARKER)


def bash_blocks(text: str) -> list[Block]:
    """The guide's fenced ``bash`` blocks, in order."""
    blocks, lines, start, body = [], text.splitlines(), None, []
    for i, line in enumerate(lines, 1):
        if start is None and re.match(r"^```bash\s*$", line):
            start, body = i, []
        elif start is not None and line.startswith("```"):
            blocks.append(Block(start, "\n".join(body) + "\n"))
            start = None
        elif start is not None:
            body.append(line)
    assert start is None, f"docs/guide.md: the block opened at line {start} is not closed"
    return blocks


def placeholders(root: Path, capture: Path, teleop: Path, splatfacto: Path) -> dict[str, str]:
    """The guide's placeholders (its table) -> the test's paths. The scene is a folder of the test's (a path
    works wherever a scene name does), so nothing is written into the repository."""
    return {"configs/my_room.yaml": str(root / "configs" / "my_room.yaml"),
            "outputs/my_room": str(root / "outputs" / "my_room"),
            "/path/to/walkthrough": str(capture), "/path/to/teleop_dataset": str(teleop),
            "/path/to/splatfacto_run": str(splatfacto), "my_room": str(root / "scenes" / "my_room")}


def substitute(code: str, mapping: dict[str, str]) -> str:
    """``code`` with every placeholder replaced in one pass (longest first; ``my_room`` only as a word)."""
    keys = sorted(mapping, key=len, reverse=True)
    pattern = "|".join(rf"(?<![\w/.-]){re.escape(k)}(?![\w/.-])" if k == "my_room" else re.escape(k) for k in keys)
    return re.sub(pattern, lambda m: mapping[m.group(0)], code)


# ----------------------------------------------------------------------------- the fast checks
def test_guide_blocks_placeholders_and_config(tmp_path):
    """Without running anything: every placeholder is in the guide's table and used; the skipped blocks are
    GPU lines only; every ``airvla-synth`` subcommand exists; the config the guide writes loads (its quick
    values are real keys in range); the cameras it maps are the keys the end-to-end test writes."""
    text = GUIDE.read_text()
    blocks = bash_blocks(text)
    table = text.split("**Quick first try.**")[0]
    mapping = placeholders(Path("/tmp/r"), Path("/tmp/c"), Path("/tmp/t"), Path("/tmp/s"))
    for key in mapping:
        assert f"`{key}`" in table, f"placeholder {key} is not in the guide's table"
        assert any(key in b.code for b in blocks), f"placeholder {key} is used by no command"
    skipped = [b for b in blocks if b.skipped]
    assert skipped, "the guide has GPU-only lines"
    for b in skipped:
        commands = [c for c in b.code.splitlines()[1:] if c.strip() and not c.startswith(" ")]
        assert all(c.startswith(("ns-train", "ns-export")) or "--policy.device=cuda" in b.code for c in commands), b
    run = [substitute(b.code, mapping) for b in blocks if not b.skipped]
    for code in run:
        assert "/path/to/" not in code, code
        for sub in re.findall(r"airvla-synth (\S+)", code):
            assert sub in COMMANDS, f"airvla-synth {sub}: no such command"
    config_blocks = [c for c in run if "cat > /tmp/r/configs/my_room.yaml" in c]
    assert len(config_blocks) == 1
    body = config_blocks[0].split("<<'EOF'\n", 1)[1].split("\nEOF\n")[0]
    doc = yaml.safe_load(body)
    assert doc["scene"] == "/tmp/r/scenes/my_room" and doc["work_dir"] == "/tmp/r/outputs/my_room"
    (tmp_path / "my_room.yaml").write_text(body)
    cfg = load_config(tmp_path / "my_room.yaml", [f"scene={TRUE_SCENE}"])  # the quick values are valid keys
    assert cfg.train.iterations == doc["train"]["iterations"] and cfg.episodes == doc["episodes"]
    export = next(c for c in run if "export:" in c and "match:" in c)
    for key in TELEOP_CAMERAS:
        assert key in export


# ----------------------------------------------------------------------------- the room's inputs
def user_capture(simulated: Path, out: Path) -> Path:
    """A user's capture folder from a simulated walk-through: its frames and camera.json, the mocap as a
    ``MOCAP_HZ`` stream starting before the first frame and ending after the last (poses interpolated between
    the per-frame rows, held at the ends) on a clock with another origin, and ``images.csv`` with each
    frame's time stamp on that clock."""
    shutil.copytree(simulated / "images", out / "images")
    shutil.copy(simulated / "camera.json", out / "camera.json")
    rows = np.loadtxt(simulated / "mocap.csv", delimiter=",", skiprows=1)
    t, p, q = rows[:, 0], rows[:, 1:4], rows[:, 4:8]
    clock0 = 1000.0
    stream = np.arange(t[0] - 0.5, t[-1] + 0.5, 1.0 / MOCAP_HZ)
    held = np.clip(stream, t[0], t[-1])
    ps = np.stack([np.interp(held, t, p[:, i]) for i in range(3)], axis=1)
    qs = Slerp(t, Rotation.from_quat(q[:, [1, 2, 3, 0]]))(held).as_quat()[:, [3, 0, 1, 2]]
    lines = ["t,x,y,z,qw,qx,qy,qz"] + [",".join(f"{v:.9f}" for v in (clock0 + ti, *pi, *qi))
                                        for ti, pi, qi in zip(stream, ps, qs, strict=True)]
    (out / "mocap.csv").write_text("\n".join(lines) + "\n")
    names = sorted(f.name for f in (out / "images").iterdir())
    assert len(names) == len(t)
    (out / "images.csv").write_text("image,t\n" + "".join(f"{n},{clock0 + ti:.6f}\n" for n, ti in zip(names, t,
                                                                                                     strict=True)))
    return out


def flight_curve(lateral: float, vertical: float):
    """A smooth path (spline through control points) from a hover before ci_tiny's gate (x = 0, facing +x,
    opening centre z = 1.1) through it at (lateral, vertical) off centre, to a hover above the penguin."""
    pts = np.array([[-1.2, lateral - 0.1, 1.0], [-0.6, lateral - 0.03, 1.05], [-0.25, lateral, 1.1 + vertical],
                    [0.0, lateral, 1.1 + vertical], [0.3, 0.8 * lateral, 1.15 + vertical], [0.8, 0.05, 1.5],
                    [1.1, 0.0, 1.7]])
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    return make_interp_spline(arc / arc[-1], pts, k=3, bc_type="natural")


def smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u ** 3 * (10 - 15 * u + 6 * u * u)


def write_seed_flights(folder: Path) -> list[Path]:
    """Two hand-flown-like mocap logs (120 Hz, 1 mm noise, small attitude noise): 2 s hover, 6 s of flight
    through the gate at `SEED_CROSSINGS`, 2 s hover."""
    folder.mkdir(parents=True)
    paths = []
    for i, (lateral, vertical) in enumerate(SEED_CROSSINGS):
        rng = np.random.default_rng(i)
        t = np.arange(0.0, 10.0, 1.0 / MOCAP_HZ)
        p = flight_curve(lateral, vertical)(smoothstep((t - 2.0) / 6.0)) + rng.normal(0.0, 0.001, (len(t), 3))
        yaw = 0.1 * np.sin(np.pi * smoothstep((t - 2.0) / 6.0)) + rng.normal(0.0, 0.003, len(t))
        q = np.stack([np.cos(yaw / 2), rng.normal(0, 0.004, len(t)), rng.normal(0, 0.004, len(t)), np.sin(yaw / 2)], 1)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        lines = ["t,x,y,z,qw,qx,qy,qz"] + [",".join(f"{v:.6f}" for v in (2000.0 + ti, *pi, *qi))
                                            for ti, pi, qi in zip(t, p, q, strict=True)]
        paths.append(folder / f"pilot_{i + 1:02d}.csv")
        paths[-1].write_text("\n".join(lines) + "\n")
    return paths


def write_teleop_dataset(root: Path, task: str) -> Path:
    """A teleoperation dataset written with LeRobot's own API: two 8 s flights through the gate at 10 fps,
    state x, y, z, yaw, pad_0, pad_1, gripper (open), delta actions (next state minus state, 3 mm / 3 mrad
    of setpoint noise; gripper command -1 = open), three cameras under other keys at 64 x 64."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # lazy: LeRobot is heavy

    size = TELEOP_SIZE
    video = {"dtype": "video", "shape": (size, size, 3), "names": ["height", "width", "channels"]}
    features = {**{k: dict(video) for k in TELEOP_CAMERAS},
                "observation.state": {"dtype": "float32", "shape": (7,), "names": list(TELEOP_NAMES)},
                "action": {"dtype": "float32", "shape": (7,), "names": list(TELEOP_NAMES)}}
    ds = LeRobotDataset.create(repo_id="my_lab/teleop", fps=10, features=features, root=root,
                               robot_type="my_quadrotor", use_videos=True)
    rng = np.random.default_rng(7)
    yy, xx = np.mgrid[0:size, 0:size]
    for e, (lateral, vertical) in enumerate([(0.1, 0.0), (-0.05, 0.08)]):
        u = smoothstep(np.arange(0.0, 8.0, 0.1) / 7.0)
        p = flight_curve(lateral, vertical)(u)
        s = np.concatenate([p, 0.1 * np.sin(np.pi * u)[:, None], np.zeros((len(u), 2)), np.ones((len(u), 1))], 1)
        for k in range(len(u)):
            a = s[min(k + 1, len(u) - 1)] - s[k]
            a[:4] += rng.normal(0.0, 0.003, 4)
            a[6] = -1.0
            image = np.stack([xx * 255 // size, yy * 255 // size, np.full_like(xx, (7 * k + 40 * e) % 255)], -1)
            ds.add_frame({**{key: image.astype(np.uint8) for key in TELEOP_CAMERAS},
                          "observation.state": s[k].astype(np.float32), "action": a.astype(np.float32),
                          "task": task})
        ds.save_episode()
    ds.finalize()
    return root


def fill_in_scene(path: Path, truth: dict) -> None:
    """What the author does by hand: every ``key: TODO`` line of ``scene.yaml`` gets the true value, and
    the external camera goes where the (procedural) room's camera is. Comments are kept."""
    out, section = [], None
    for line in path.read_text().splitlines():
        top = re.match(r"^([a-z_]+):", line)
        if top:
            section = top.group(1)
        todo = re.match(r"^(\s*)([a-z_]+): TODO(.*)$", line)
        if todo:
            indent, key, rest = todo.groups()
            line = f"{indent}{key}: {json.dumps(truth[key] if not indent else truth[section][key])}{rest}"
        external = re.match(r"^(\s+)external: \{.*\}\s*$", line)
        if external and section == "cameras":
            line = f"{external.group(1)}external: {json.dumps(truth['cameras']['external'])}"
        out.append(line)
    path.write_text("\n".join(out) + "\n")
    assert "TODO" not in "\n".join(x.split("#")[0] for x in out)


def write_splatfacto_export(trained: Path, folder: Path, seed: int = 3) -> dict:
    """A stand-in for ``ns-export gaussian-splat``: the trained splat (SH degree 0) moved into a random
    normalized frame p_ns = s (R p + t) (the test's own arithmetic: means, quaternions q_ns = q_R q, scales
    x s), written as ``splat.ply`` beside nerfstudio's ``dataparser_transforms.json`` (``transform`` = [R | t],
    ``scale`` = s). Returns the trained splat's arrays for the comparison after the import."""
    g = load_ply(trained)
    assert g.sh.shape[1] == 1, "the quick splat has SH degree 0 (no SH bands to rotate here)"
    rng = np.random.default_rng(seed)
    rot = Rotation.random(random_state=seed)
    R, t, s = rot.as_matrix(), rng.uniform(-2.0, 2.0, 3), float(rng.uniform(0.3, 0.6))
    means = s * (g.means.astype(float) @ R.T + t)
    quats = (rot * Rotation.from_quat(g.quats[:, [1, 2, 3, 0]].astype(float))).as_quat()[:, [3, 0, 1, 2]]
    folder.mkdir(parents=True)
    save_ply(Gaussians(means, quats, g.scales * s, g.opacities, g.sh), folder / "splat.ply")
    (folder / "dataparser_transforms.json").write_text(json.dumps(
        {"transform": np.hstack([R, t[:, None]]).tolist(), "scale": s}, indent=2))
    return {"means": g.means.copy(), "scales": g.scales.copy(), "quats": g.quats.copy(), "count": len(g)}


# ----------------------------------------------------------------------------- the end-to-end run
@pytest.fixture(scope="module")
def room(tmp_path_factory, run_cli):
    """The folders the guide's placeholders stand for; the capture, seed flights and teleop dataset written."""
    root = tmp_path_factory.mktemp("guide")
    for sub in ("configs", "scenes", "outputs"):
        (root / sub).mkdir()
    simulated = root / "simulated"
    assert run_cli("capture", "--config", TRUE_SCENE, f"work_dir={simulated}", *CAPTURE_OVERRIDES) == 0
    capture = user_capture(simulated / "capture", root / "inputs" / "walkthrough")
    write_seed_flights(capture / "flights")
    truth = load_scene(TRUE_SCENE)
    teleop = write_teleop_dataset(root / "inputs" / "teleop_dataset", truth.tasks[0])
    return {"root": root, "capture": capture, "teleop": teleop, "splatfacto": root / "inputs" / "splatfacto_run",
            "truth": truth}


def run_block(code: str, env: dict[str, str]) -> tuple[subprocess.CompletedProcess, float]:
    start = time.perf_counter()
    proc = subprocess.run(["bash", "-euo", "pipefail", "-c", code], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=BLOCK_TIMEOUT_S)
    return proc, time.perf_counter() - start


@pytest.mark.slow
def test_the_guide_runs_end_to_end(room, tmp_path):
    root, truth = room["root"], room["truth"]
    mapping = placeholders(root, room["capture"], room["teleop"], room["splatfacto"])
    work = Path(mapping["outputs/my_room"])
    scene_yaml = Path(mapping["my_room"]) / "scene.yaml"
    shims = tmp_path / "bin"
    shims.mkdir()
    (shims / "airvla-synth").write_text(f'#!/bin/sh\nexec "{sys.executable}" -m airvla_synth.cli "$@"\n')
    (shims / "airvla-synth").chmod(0o755)
    pythonpath = [str(REPO), str(REPO / "plugins" / "lerobot_env_airvla"), os.environ.get("PYTHONPATH", "")]
    env = {**os.environ, "PATH": f"{shims}:{Path(sys.executable).parent}:{os.environ['PATH']}",
           "PYTHONPATH": ":".join(p for p in pythonpath if p), "HF_HUB_OFFLINE": "1", "OMP_WAIT_POLICY": "PASSIVE"}

    blocks = bash_blocks(GUIDE.read_text())
    timings, trained = [], None
    for block in blocks:
        if block.skipped:
            timings.append((block.line, "skipped (needs a GPU)", 0.0))
            continue
        if "/path/to/splatfacto_run" in block.code:  # step 5b: "your nerfstudio export"
            trained = write_splatfacto_export(work / "splat" / "splat.ply", room["splatfacto"])
        code = substitute(block.code, mapping)
        proc, seconds = run_block(code, env)
        first = next(c for c in block.code.splitlines() if c.strip() and not c.startswith("#"))
        timings.append((block.line, first[:70], seconds))
        if proc.returncode != 0:
            pytest.fail(f"docs/guide.md block at line {block.line} exited {proc.returncode}:\n{code}\n--- output "
                        f"(tail) ---\n{(proc.stdout + proc.stderr)[-4000:]}")
        if "airvla-synth scene init" in block.code:  # step 3: the author fills in the TODOs by hand
            fill_in_scene(scene_yaml, truth.values())
    print("\n".join(f"guide line {line:4d}: {seconds:6.1f} s  {what}" for line, what, seconds in timings))
    print(f"total {sum(s for *_, s in timings):.0f} s")
    assert trained is not None, "the guide imports a nerfstudio splat (step 5b)"

    # step 2: metric, every frame registered, millimetre residuals
    alignment = json.loads((work / "colmap" / "alignment.json").read_text())
    assert alignment["frame"] == "mocap" and alignment["registered"] == alignment["images"] == 64
    assert alignment["sim3"]["residual_rmse_m"] < 0.01
    # step 3: the floor and room estimated from the COLMAP points
    spec = yaml.safe_load(scene_yaml.read_text())
    assert abs(spec["room"]["min"][2] - truth.room.min[2]) < 0.05
    assert spec["seeds"] == [str(room["capture"] / "flights" / f"pilot_0{i}.csv") for i in (1, 2)]
    # step 5b: the imported splat is the trained one, back in the mocap frame
    imported = load_ply(work / "splat" / "splat.ply")
    assert len(imported) == trained["count"]
    assert np.abs(imported.means - trained["means"]).max() < 1e-4
    assert np.abs(imported.scales - trained["scales"]).max() < 1e-5
    dots = np.abs(np.sum(imported.quats / np.linalg.norm(imported.quats, axis=1, keepdims=True)
                         * trained["quats"] / np.linalg.norm(trained["quats"], axis=1, keepdims=True), axis=1))
    assert dots.min() > 1 - 1e-5
    # step 6: the true spec agrees with the splat (on the imported splat, checked again inside run)
    report = json.loads((work / "scene_check" / "report.json").read_text())
    assert report["passed"], report["failures"]
    # step 7: each seed flight crosses the gate where the test flew it
    seeds = json.loads((work / "seeds" / "seeds.json").read_text())["seeds"]
    assert [s["name"] for s in seeds] == ["pilot_01.csv", "pilot_02.csv"]
    for s, crossing in zip(seeds, SEED_CROSSINGS, strict=True):
        assert np.allclose(s["crossing_offset"], crossing, atol=0.01), (s["crossing_offset"], crossing)
    # steps 8-9: the synthetic dataset has the teleop dataset's schema, drawn around the seed flights
    assert schema_differences(DatasetInfo.read(room["teleop"]), DatasetInfo.read(work / "dataset")) == []
    table = read_synthesis_table(work / "dataset")
    assert len(table) == 3 and set(table["seed_flight"]) == {"pilot_01.csv", "pilot_02.csv"}
    run_report = json.loads((work / "report" / "report.json").read_text())
    assert run_report["dataset_schema"]["action"] == "delta"
    # step 10: the merged training set loads, the real episodes first
    merged = open_dataset(work / "training_set")
    assert merged.meta.total_episodes == 5 and list(merged.meta.video_keys) == list(TELEOP_CAMERAS)
    assert len(merged) == merged.meta.total_frames and merged[len(merged) - 1]["observation.state"].shape == (7,)
    assert list(read_synthesis_table(work / "training_set")["episode_index"]) == [2, 3, 4]
    # step 11: a checkpoint
    assert (work / "train" / "act" / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()
    # step 12: the bounds and the trained policy, in the splat
    oracle = json.loads((work / "eval" / "oracle" / "eval.json").read_text())
    assert oracle["episodes_flown"] == 5 and oracle["success_rate"] >= 0.8, oracle["reasons"]
    hover = json.loads((work / "eval" / "hover" / "eval.json").read_text())
    assert hover["success_rate"] == 0.0
    trained_eval = json.loads((work / "eval" / "act_000004" / "eval.json").read_text())
    assert trained_eval["policy_kind"] == "checkpoint" and trained_eval["episodes_flown"] == 2
    info = json.loads((work / "lerobot_eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
