"""Seed flights: real flights (a mocap CSV, a LeRobot dataset) as the nominal of the rollouts.

The seed flight here is hand-flown-like and written in the test: a take-off, a hover, a smooth flight
through ci_tiny's gate off-centre (crossing at lateral +0.15 m, vertical +0.10 m), a hover over the
penguin and a drift away, sampled at 100 Hz with 1.5 mm mocap noise, two marker-glitch outliers, a 70 ms
dropout and rows out of order. Where it crosses the gate plane is known from the noise-free curve (a
spline root, independent of the package), and every check reads the written files or the package's
outputs with its own arithmetic.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from scipy.interpolate import make_interp_spline
from scipy.optimize import brentq

from airvla_synth.config import load_config
from airvla_synth.randomize.attempt import fly_attempt
from airvla_synth.randomize.seeds import load_seed_flights, seed_for_attempt, seed_paths, seed_sources
from airvla_synth.randomize.trajectory_files import read_attempt
from airvla_synth.scene.spec import load_scene
from airvla_synth.stages.trajectories import trajectories_stage_digest

CURVE = np.array([[-1.2, -0.15, 1.0], [-0.7, -0.05, 1.08], [-0.3, 0.1, 1.17], [0.0, 0.15, 1.2],
                  [0.35, 0.14, 1.32], [0.8, 0.05, 1.6], [1.1, 0.0, 1.75]])
"""The flight's control points (world m): start hover, through ci_tiny's gate (centre (0, 0, 1.1)) at
(0, 0.15, 1.2), to a hover 1.25 m above the penguin's base (1.1, 0, 0.5)."""
FLY = (3.0, 9.0)
"""The flight from the start hover to the goal hover, s on the log's clock."""


def _smoothstep(u):
    u = np.clip(u, 0.0, 1.0)
    return u ** 3 * (10 - 15 * u + 6 * u * u)


def _curve(offset=(0.0, 0.0, 0.0)):
    pts = CURVE + np.asarray(offset)
    d = np.r_[0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    return make_interp_spline(d / d[-1], pts, k=3, bc_type="natural")


def hand_flown(t, offset=(0.0, 0.0, 0.0)):
    """Noise-free positions [T, 3] and yaws [T] of the flight: on the floor, take-off (0.5-2 s), hover,
    fly (3-9 s, rest to rest along the curve), hover, drift away (10.5-12 s)."""
    spline = _curve(offset)
    start = CURVE[0] + np.asarray(offset)
    floor = np.array([start[0], start[1], 0.12])
    p = floor + _smoothstep((t - 0.5) / 1.5)[:, None] * (start - floor)
    flying = t >= FLY[0]
    p[flying] = spline(_smoothstep((t[flying] - FLY[0]) / (FLY[1] - FLY[0])))
    p = p + _smoothstep((t - 10.5) / 1.5)[:, None] * np.array([0.0, -0.5, -0.3])
    yaw = 0.12 * np.sin(np.pi * np.clip((t - FLY[0]) / (FLY[1] - FLY[0]), 0, 1))
    return p, yaw


def true_crossing(offset=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Where the noise-free flight crosses the gate plane x = 0 (ci_tiny's gate faces +x)."""
    spline = _curve(offset)
    return spline(brentq(lambda u: spline(u)[0], 0.2, 0.8))


def write_csv(path, t, p, yaw, rng, columns=("t", "x", "y", "z", "qw", "qx", "qy", "qz"), extra=False):
    """A mocap log: q_WB from the yaw with a little roll/pitch noise (small-angle, normalised)."""
    roll, pitch = rng.normal(0, 0.01, len(t)), rng.normal(0, 0.01, len(t))
    half = 0.5 * (yaw + rng.normal(0, 0.005, len(t)))
    q = np.stack([np.cos(half), 0.5 * roll, 0.5 * pitch, np.sin(half)], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    cols = {"t": t, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2],
            "qz": q[:, 3], "timestamp": t}
    header = list(columns) + (["marker_count"] if extra else [])
    rows = [",".join(f"{cols[c][i]:.6f}" for c in columns) + (",5" if extra else "") for i in range(len(t))]
    path.write_text(",".join(header) + "\n" + "\n".join(rows) + "\n")
    return path


def noisy_flight(seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 12.0, 0.01)
    p, yaw = hand_flown(t)
    return rng, t, p + rng.normal(0, 0.0015, p.shape), yaw


@pytest.fixture(scope="module")
def flight_csv(tmp_path_factory):
    """The hand-flown-like log with its defects, columns in another order plus an extra one."""
    rng, t, p, yaw = noisy_flight()
    p[400] += [0.25, 0.0, 0.0]  # marker glitches: single-sample spikes
    p[655] += [0.0, -0.2, 0.1]
    keep = np.ones(len(t), bool)
    keep[520:527] = False  # a 70 ms dropout
    t, p, yaw = t[keep], p[keep], yaw[keep]
    order = np.arange(len(t))
    order[[300, 301]] = order[[301, 300]]  # rows logged out of order
    return write_csv(tmp_path_factory.mktemp("seed") / "flight.csv", t[order], p[order], yaw[order], rng,
                     columns=("x", "y", "z", "t", "qw", "qx", "qy", "qz"), extra=True)


@pytest.fixture(scope="module")
def seeded_run(flight_csv, tmp_path_factory):
    work = tmp_path_factory.mktemp("seeded_run")
    from airvla_synth.cli import main

    overrides = [f"seeds={flight_csv}", f"work_dir={work}", "episodes=4", "randomize.rollouts_per_seed=2"]
    assert main(["trajectories", "--config", "ci_tiny", *overrides]) == 0
    return work, overrides


def _episodes(work):
    files = sorted((work / "trajectories").glob("episode_*.json"))
    return [(np.load(f.with_suffix(".npz")), json.loads(f.read_text())) for f in files]


def _plane_crossing(p: np.ndarray) -> np.ndarray:
    """The one forward crossing of x = 0 by the path p [T, 3], interpolated linearly."""
    k = np.flatnonzero((p[:-1, 0] < 0) & (p[1:, 0] >= 0))
    assert len(k) == 1
    k = int(k[0])
    f = p[k, 0] / (p[k, 0] - p[k + 1, 0])
    return p[k] + f * (p[k + 1] - p[k])


# ----------------------------------------------------------------------------- the must-show
def test_rollouts_cross_the_gate_where_the_seed_flight_did(seeded_run, flight_csv):
    work, _ = seeded_run
    episodes = _episodes(work)
    assert len(episodes) == 4
    cross = true_crossing()
    assert cross[1] == pytest.approx(0.15, abs=1e-6) and cross[2] == pytest.approx(1.2, abs=1e-6)
    kinds = set()
    for npz, meta in episodes:
        draws = meta["draws"]
        assert draws["seed_flight"] == {"name": "flight.csv", "file": "flight.csv", "episode": None, "index": 0}
        kinds.add(meta["kind"])
        # the nominal the MPC tracked (x_ref) crosses where the seed flight did, and so does the flown path
        ref_error = np.linalg.norm(_plane_crossing(npz["x_ref"][:, :3]) - cross)
        flown_error = np.linalg.norm(_plane_crossing(npz["x"][:, :3]) - cross)
        assert ref_error < 0.10 and flown_error < 0.10, (meta["attempt_index"], ref_error, flown_error)
        assert ref_error < 0.01  # the crossing is one of the reference's waypoints
        # x0 is drawn around the seed's start (the start hover), the goal is the seed's hover
        half = np.asarray(load_config("ci_tiny").randomize.x0_position)
        assert np.all(np.abs(np.asarray(draws["x0"][:3]) - CURVE[0]) <= half + 0.01)
        assert np.linalg.norm(np.asarray(draws["goal"]) - CURVE[-1]) < 0.02
        assert np.linalg.norm(npz["x"][-1, :3] - CURVE[-1]) < 0.15
        # the dataset's synthesis column comes from the trajectory files
        assert read_attempt(work / "trajectories", meta["attempt_index"]).synthesis["seed_flight"] == "flight.csv"
    assert kinds == {"nominal", "recovery"}
    summary = json.loads((work / "trajectories" / "summary.json").read_text())
    assert summary["accepted_by_seed"] == {"flight.csv": 4}


def test_attempt_regenerated_alone_is_bit_identical_with_seeds(seeded_run):
    work, overrides = seeded_run
    config = load_config("ci_tiny", overrides)
    npz, meta = _episodes(work)[-1]
    again = fly_attempt(config.attempt, load_scene(config.scene), meta["attempt_index"])
    assert again.accepted
    np.testing.assert_array_equal(again.rollout.x, npz["x"])
    np.testing.assert_array_equal(again.rollout.u, npz["u"])
    np.testing.assert_array_equal(again.rollout.x_ref, npz["x_ref"])


def test_seeds_command_reports_the_cleaning_and_the_fit(flight_csv, run_cli, tmp_path, capsys):
    assert run_cli("seeds", "--config", "ci_tiny", f"seeds={flight_csv}", f"work_dir={tmp_path}") == 0
    out = capsys.readouterr().out
    assert "seed 0 flight.csv: 1193 samples at 100 Hz" in out and "2 outliers" in out and "max deviation" in out
    report = json.loads((tmp_path / "seeds" / "seeds.json").read_text())["seeds"][0]
    assert report["rows"] == 1193 and report["outliers"] == 2 and report["rows_out_of_order"] == 1
    assert report["gaps_fixed"] >= 1 and report["longest_gap_s"] == pytest.approx(0.08, abs=1e-6)
    # the kept segment is the flight from the start hover to the goal hover: take-off and drift-away cut off
    lo, hi = report["segment_s"]
    assert FLY[0] - 0.1 < lo < FLY[0] + 0.5 and FLY[1] - 0.5 < hi < FLY[1] + 0.1
    assert report["max_deviation_m"] <= load_config("ci_tiny").randomize.seed_fit_tolerance
    np.testing.assert_allclose(report["crossing_offset"], [0.15, 0.10], atol=0.005)
    png = (tmp_path / "seeds" / "seeds.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_fitted_reference_follows_the_true_flight(flight_csv):
    """Independent of the fit's own deviation measure: every course sample of the reference lies within
    3 cm of the noise-free flight (densely sampled), and it is dynamically feasible."""
    config = load_config("ci_tiny", [f"seeds={flight_csv}"])
    (flight,) = load_seed_flights(config.seeds, load_scene(config.scene), config.randomize, config.dynamics)
    ref = flight.reference
    assert ref.feasible
    truth, _ = hand_flown(np.linspace(*FLY, 20001))
    course = ref.x[ref.t <= ref.waypoint_times[-1], :3]
    d = np.sqrt(((course[:, None, :] - truth[None, ::4, :]) ** 2).sum(-1)).min(axis=1)
    assert d.max() < 0.03, d.max()
    veh = config.vehicle
    assert ref.u[:, 0].min() >= veh.thrust_min and ref.u[:, 0].max() <= veh.thrust_max
    assert np.all(np.abs(ref.u[:, 1:]) <= np.asarray(veh.rate_max))


# ----------------------------------------------------------------------------- bad seed logs
def _bad(kind: str, path):
    rng, t, p, yaw = noisy_flight(1)
    if kind == "gap":
        keep = (t < 5.0) | (t > 5.5)
        return write_csv(path, t[keep], p[keep], yaw[keep], rng), ["time gap of 0.5", "line 502"]
    if kind == "jump":
        p[t >= 5.0] += [0.0, 0.3, 0.0]
        return write_csv(path, t, p, yaw, rng), ["position jumps 0.30", "line 502"]
    if kind == "missing":
        return write_csv(path, t, p, yaw, rng, columns=("t", "x", "y", "z", "qw", "qy", "qz")), ["missing column qx"]
    if kind == "frame":  # shifted sideways: the gate plane is crossed on the left bar (y = 0.43)
        return write_csv(path, t, p + [0.0, 0.28, 0.0], yaw, rng), ["passes through the gate frame"]
    if kind == "close":  # inside the opening but 5 cm from the left bar: the vehicle sphere touches it
        words = ["comes within", "of the gate frame, closer than vehicle.radius"]
        return write_csv(path, t, p + [0.0, 0.20, 0.0], yaw, rng), words
    raise ValueError(kind)


@pytest.mark.parametrize("kind", ["gap", "jump", "missing", "frame", "close"])
def test_bad_seed_csv_is_exit_2_naming_file_and_fault(kind, run_cli, tmp_path, capsys):
    path, words = _bad(kind, tmp_path / f"{kind}.csv")
    assert run_cli("seeds", "--config", "ci_tiny", f"seeds={path}", f"work_dir={tmp_path}") == 2
    err = capsys.readouterr().err
    assert str(path) in err and all(w in err for w in words), err
    assert not (tmp_path / "seeds").exists()


def test_bad_seed_stops_the_trajectories_stage_before_it_flies(run_cli, tmp_path, capsys):
    path, words = _bad("frame", tmp_path / "frame.csv")
    assert run_cli("trajectories", "--config", "ci_tiny", f"seeds={path}", f"work_dir={tmp_path}") == 2
    assert str(path) in capsys.readouterr().err
    assert not (tmp_path / "trajectories").exists()


# ----------------------------------------------------------------------------- LeRobot dataset seeds
def write_teleop_dataset(root, offsets, fps=30):
    """A teleoperation-like LeRobot dataset written with LeRobot's own API: state (x, y, z, roll, pitch,
    yaw, gripper), absolute actions, one episode per offset of the flight."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    names = ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]
    features = {"observation.state": {"dtype": "float32", "shape": (7,), "names": names},
                "action": {"dtype": "float32", "shape": (7,), "names": names}}
    ds = LeRobotDataset.create("test/teleop", fps=fps, features=features, root=root, robot_type="quadrotor",
                               use_videos=False)
    t = np.arange(0.0, 12.0, 1.0 / fps)
    for offset in offsets:
        p, yaw = hand_flown(t, offset)
        state = np.zeros((len(t), 7), np.float32)
        state[:, :3], state[:, 5], state[:, 6] = p, yaw, 1.0
        for k in range(len(t)):
            ds.add_frame({"observation.state": state[k], "action": state[min(k + 1, len(t) - 1)],
                          "task": "fly through the gate and hover above the penguin"})
        ds.save_episode()
    ds.finalize()
    return root


def test_lerobot_dataset_episodes_are_seed_flights(run_cli, tmp_path):
    offsets = [(0.0, 0.0, 0.0), (0.0, -0.2, -0.05)]
    root = write_teleop_dataset(tmp_path / "teleop", offsets)
    work = tmp_path / "work"
    assert run_cli("trajectories", "--config", "ci_tiny", f"seeds={root}", f"work_dir={work}", "episodes=2",
                   "randomize.rollouts_per_seed=1") == 0
    episodes = _episodes(work)
    assert [m["attempt_index"] for _, m in episodes] == [0, 1]
    for (npz, meta), offset in zip(episodes, offsets, strict=True):
        e = meta["attempt_index"]  # rollouts_per_seed = 1: attempt k around episode k
        assert meta["draws"]["seed_flight"] == {"name": f"teleop:{e}", "file": "teleop", "episode": e, "index": e}
        assert np.linalg.norm(_plane_crossing(npz["x_ref"][:, :3]) - true_crossing(offset)) < 0.02
        assert np.linalg.norm(_plane_crossing(npz["x"][:, :3]) - true_crossing(offset)) < 0.10


def test_dataset_without_yaw_names_what_it_has(run_cli, tmp_path, capsys):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {"observation.state": {"dtype": "float32", "shape": (3,), "names": ["x", "y", "z"]}}
    ds = LeRobotDataset.create("test/noyaw", fps=10, features=features, root=tmp_path / "noyaw", use_videos=False)
    for _ in range(3):
        ds.add_frame({"observation.state": np.zeros(3, np.float32), "task": "hover"})
    ds.save_episode()
    ds.finalize()
    assert run_cli("seeds", "--config", "ci_tiny", f"seeds={tmp_path / 'noyaw'}", f"work_dir={tmp_path}") == 2
    err = capsys.readouterr().err
    assert "info.json" in err and "x, y, z, yaw" in err and "observation.state [x, y, z]" in err


# ----------------------------------------------------------------------------- sources, assignment, digests
def test_seed_sources_columns_and_assignment(flight_csv, tmp_path):
    spec = load_scene("ci_tiny")
    folder = tmp_path / "logs"
    folder.mkdir()
    rng, t, p, yaw = noisy_flight(2)
    write_csv(folder / "b.csv", t, p, yaw, rng, columns=("timestamp", "x", "y", "z", "qw", "qx", "qy", "qz"))
    (folder / "a.csv").write_bytes(flight_csv.read_bytes())
    (folder / "notes.txt").write_text("not a log")
    config = load_config("ci_tiny", [f"seeds={folder},{flight_csv}", "randomize.seed_columns={time: timestamp}",
                                     "randomize.rollouts_per_seed=3"])
    assert [s.path.name for s in seed_sources(config.seeds, spec)] == ["a.csv", "b.csv", "flight.csv"]
    # the mapping renames t for every CSV: a.csv and flight.csv have no "timestamp" column
    from airvla_synth.errors import InputError

    with pytest.raises(InputError, match="missing column timestamp"):
        load_seed_flights(config.seeds, spec, config.randomize, config.dynamics)
    config = load_config("ci_tiny", [f"seeds={folder / 'b.csv'},{flight_csv}", "randomize.rollouts_per_seed=3",
                                     "randomize.seed_columns={time: timestamp}"])
    with pytest.raises(InputError, match=str(flight_csv)):
        load_seed_flights(config.seeds, spec, config.randomize, config.dynamics)
    config = load_config("ci_tiny", [f"seeds=[{folder / 'b.csv'}, {folder / 'b.csv'}]", "randomize.rollouts_per_seed=3",
                                     "randomize.seed_columns={time: timestamp}"])
    flights = load_seed_flights(config.seeds, spec, config.randomize, config.dynamics)
    assert [f.index for f in flights] == [0, 1]
    # attempt k flies around seed (k // 3) mod 2
    assert [seed_for_attempt(flights, k, 3).index for k in range(8)] == [0, 0, 0, 1, 1, 1, 0, 0]
    assert seed_for_attempt((), 5, 3) is None
    # the scene's seeds: are relative to its folder; seeds= replaces them
    scene = dataclasses.replace(spec, seeds=["logs/b.csv"], directory=str(tmp_path))
    assert seed_paths(load_config("ci_tiny").seeds, scene) == [tmp_path / "logs" / "b.csv"]
    assert seed_paths(load_config("ci_tiny", [f"seeds={flight_csv}"]).seeds, scene) == [flight_csv]
    with pytest.raises(InputError, match="unknown seed column"):
        load_config("ci_tiny", ["randomize.seed_columns={stamp: t}"])


def test_trajectory_digest_follows_the_seed_file_content(flight_csv, tmp_path):
    copy = tmp_path / "flight.csv"
    copy.write_bytes(flight_csv.read_bytes())
    config = load_config("ci_tiny", [f"seeds={copy}"])
    spec = load_scene(config.scene)
    before = trajectories_stage_digest(config, spec)
    assert before != trajectories_stage_digest(load_config("ci_tiny"), spec)
    moved = tmp_path / "elsewhere"
    moved.mkdir()
    (moved / "flight.csv").write_bytes(copy.read_bytes())
    assert trajectories_stage_digest(load_config("ci_tiny", [f"seeds={moved / 'flight.csv'}"]), spec) == before
    text = copy.read_text().splitlines()
    text[500] = text[500].replace(text[500].split(",")[0], "-0.5", 1)
    copy.write_text("\n".join(text) + "\n")
    assert trajectories_stage_digest(config, spec) != before
