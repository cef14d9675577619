"""Seed flights: real flights (mocap CSV logs, LeRobot dataset episodes) turned into nominal references.

The paper synthesizes its rollouts "from a small set of seed demonstrations". A seed flight replaces the
scene's hand-written course as the nominal of the rollouts drawn around it (`randomize.plans.draw_plan`).
World frame (the mocap frame), metres, seconds, radians. Configuration: ``seeds=`` / the scene's ``seeds:``
(which files) and the ``randomize.seed_*`` keys (how they are cleaned and fitted).

**Sources** (`seed_sources`): each path is a mocap CSV file (`airvla_synth.mocap.read_mocap_log`: a header
with t, x, y, z, qw, qx, qy, qz at any rate, other names through ``randomize.seed_columns``, extra columns
ignored), a folder of such CSVs (sorted by name), or a LeRobot dataset root (``meta/info.json``, read by
`airvla_synth.export.dataset_info.DatasetInfo`; every episode is one seed flight, its state feature found by
dimension names x, y, z, yaw, its time the ``timestamp`` column; read with
`airvla_synth.export.lerobot.open_dataset`, videos never decoded).

**Cleaning** (`clean_log`), in order; every fix is counted in the report, every error names the file and
the line (CSV) or episode and frame (dataset):

1. rows sorted by time (rows out of order counted), repeated time stamps dropped;
2. outliers dropped: a sample farther than ``seed_outlier_m`` (or its yaw ``seed_outlier_deg``) from the
   running median over ``seed_outlier_window_s`` (at least 5 samples);
3. a gap (time between consecutive samples) longer than ``seed_max_gap_s`` is an error; shorter gaps above
   1.5 x the median interval are interpolated and counted;
4. a jump is an error: the running-median path faster than ``seed_max_speed`` between consecutive samples
   (a step in the log; the running median keeps steps and drops single-sample spikes);
5. resampled at ``control_hz`` (linear in position and unwrapped yaw), smoothed with a Gaussian of
   ``seed_smoothing_s`` standard deviation.

**Cutting** (`cut_segment`): the first forward crossing of the gate plane (`acceptance.gate_crossings`)
is the seed's own crossing; the kept segment runs from the last sample before it at which the flight has
been at rest (slower than ``seed_rest_speed``) for ``seed_rest_s`` (else the log's first sample) to the
first sample after it from which the flight stays at rest for ``seed_rest_s`` (the hover; a take-off
before and a landing after are cut off), both ends moved along their rest runs to where the speed is
below a quarter of ``seed_rest_speed`` (where the vehicle is still, not where it crosses the threshold).
No forward crossing, a crossing on the frame or outside the opening, no rest after the gate, or a kept
path whose vehicle sphere (``vehicle.radius``) touches the gate frame (`scene.obstacles.clearances`) is an
error naming the file.

**Fitting** (`fit_reference`): waypoints on the cleaned path at the start, every ``seed_waypoint_spacing``
of arc length, at the gate entry and exit (``randomize.crossing_lead`` before and after the plane along
the path), the crossing point itself, and the hover point, with the seed's own times and yaws;
`dynamics.reference.plan_reference` from the seed's start state (its position, velocity and yaw, level)
fits the minimum-snap reference through them and re-times segments that break the vehicle limits. While
the reference's path deviates from the seed path by more than ``seed_fit_tolerance`` (distance of each
seed sample to the reference polyline, `recovery.path_deviation`), the worst seed sample becomes a
waypoint, up to ``seed_max_waypoints``. A reference that stays infeasible, needs more waypoints, or fails
the pre-flight path check (collisions, gate passage: `acceptance.check_path`) is an error naming the file.

**Assignment** (`seed_for_attempt`): attempt k flies around seed flight ``(k // rollouts_per_seed) mod n``
(blocks of N_s consecutive attempts per seed, then round again), so attempt k depends on (seed, k) only.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.ndimage import gaussian_filter1d, median_filter

from airvla_synth import geometry as geo
from airvla_synth.artifacts import to_jsonable
from airvla_synth.dynamics.config import DynamicsConfig
from airvla_synth.dynamics.reference import Reference, plan_reference
from airvla_synth.dynamics.state import POSITION
from airvla_synth.errors import InputError
from airvla_synth.export.dataset_info import INFO as DATASET_INFO
from airvla_synth.export.dataset_info import DatasetInfo
from airvla_synth.export.lerobot import open_dataset
from airvla_synth.mocap import MOCAP_COLUMNS, read_mocap_log
from airvla_synth.randomize.acceptance import check_goal, check_path, gate_crossings
from airvla_synth.randomize.config import RandomizeConfig
from airvla_synth.randomize.recovery import path_deviation
from airvla_synth.scene.obstacles import clearances, densify
from airvla_synth.scene.spec import SceneSpec

DATASET_TIME = "timestamp"
"""A LeRobot dataset's time column (seconds from the episode's start), unless ``seed_columns.time`` says."""
STATE_DIMENSIONS = ("x", "y", "z", "yaw")
"""The state dimensions a dataset seed needs, by name (``seed_columns`` renames them)."""
MIN_SAMPLES = 10
REST_FLOOR = 0.25
"""The kept segment's ends move along their rest runs to the first / last sample slower than this x
``seed_rest_speed``: where the vehicle is still, not where it crosses the rest threshold."""
GAP_FACTOR = 1.5
"""An interval longer than this x the median sample interval is a gap (interpolated and counted)."""


# ----------------------------------------------------------------------------- sources
@dataclass(frozen=True)
class SeedSource:
    """One seed path as named in the config or scene: a mocap CSV file or a LeRobot dataset root."""

    kind: str
    """``csv`` or ``dataset``."""
    path: Path

    def files(self) -> list[Path]:
        """The files the seed flights are read from (what their digest covers): the CSV, or a dataset's
        ``meta/info.json``, ``meta/episodes`` and ``data`` parquet files (not its videos)."""
        if self.kind == "csv":
            return [self.path]
        return [self.path / DATASET_INFO, *sorted((self.path / "meta" / "episodes").rglob("*.parquet")),
                *sorted((self.path / "data").rglob("*.parquet"))]


def seed_paths(seeds: str | list[str] | None, spec: SceneSpec) -> list[Path]:
    """The seed paths of a run: ``seeds`` (the ``seeds`` key: a list, or comma-separated; relative to the
    working directory) when set, else the scene's ``seeds:`` (relative to the scene folder)."""
    if seeds:
        items = seeds if isinstance(seeds, list) else str(seeds).split(",")
        return [Path(s.strip()) for s in items if s.strip()]
    return [spec.resolve(s) for s in spec.seeds]


def seed_sources(seeds: str | list[str] | None, spec: SceneSpec) -> list[SeedSource]:
    """The seed paths expanded: a folder of CSVs into its ``*.csv`` files (sorted), a dataset root kept whole.
    A missing path or one that is neither is an InputError naming it."""
    where = None if seeds else spec.file  # the command line / config key, or the scene file's field
    out = []
    for path in seed_paths(seeds, spec):
        if path.is_dir():
            if (path / DATASET_INFO).is_file():
                out.append(SeedSource("dataset", path))
                continue
            csvs = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() == ".csv")
            if not csvs:
                raise InputError(f"seed folder {path} holds neither a LeRobot dataset ({DATASET_INFO}) nor *.csv "
                                 "mocap logs", where, "seeds")
            out += [SeedSource("csv", p) for p in csvs]
        elif path.is_file() and path.suffix.lower() == ".csv":
            out.append(SeedSource("csv", path))
        elif path.is_file():
            raise InputError(f"seed flight {path} is neither a .csv mocap log nor a LeRobot dataset folder", where,
                             "seeds")
        else:
            raise InputError(f"seed flight {path} not found", where, "seeds")
    return out


# ----------------------------------------------------------------------------- reading
@dataclass(frozen=True)
class SeedLog:
    """One seed flight as read, in file order: time ``t`` [N] (s, the log's clock), positions ``p`` [N, 3]
    (world m), yaw [N] (rad), and ``rows`` [N] (CSV line numbers, or dataset frame indices)."""

    name: str
    """The label recorded with every rollout: the CSV's file name, or ``<dataset folder>:<episode>``."""
    file: str
    """The CSV's or dataset folder's name."""
    source: Path
    episode: int | None
    t: np.ndarray
    p: np.ndarray
    yaw: np.ndarray
    rows: np.ndarray

    def where(self, k: int) -> str:
        """The error field of sample ``k``: ``line N`` (CSV) or ``episode E, frame F`` (dataset)."""
        row = int(self.rows[k])
        return f"line {row}" if self.episode is None else f"episode {self.episode}, frame {row}"


def column_names(cfg: RandomizeConfig) -> dict[str, str]:
    """The file's name of each canonical column (`randomize.config.SEED_COLUMNS`)."""
    return {c: cfg.seed_columns.get(c, c) for c in ("x", "y", "z", "qw", "qx", "qy", "qz", "yaw")}


def read_csv_seed(path: Path, cfg: RandomizeConfig) -> SeedLog:
    """A mocap CSV seed flight (`airvla_synth.mocap.read_mocap_log`, header in any order, renames from
    ``seed_columns``; yaw from q_WB)."""
    names = {c: cfg.seed_columns.get("time" if c == "t" else c, c) for c in MOCAP_COLUMNS}
    log = read_mocap_log(path, names, hint="; map other column names with randomize.seed_columns")
    return SeedLog(path.name, path.name, path, None, log.t, log.p, np.asarray(geo.yaw_from_quat(log.q)), log.lines)


def _dimension_names(feature: dict) -> list[str] | None:
    names = feature.get("names")
    if isinstance(names, dict):  # e.g. {"motors": [...]}: one list of names
        lists = [v for v in names.values() if isinstance(v, list)]
        names = lists[0] if len(lists) == 1 else None
    return [str(n) for n in names] if isinstance(names, list) else None


def find_state_feature(features: dict, cfg: RandomizeConfig, info_path: Path) -> tuple[str, list[int]]:
    """(feature key, indices of x, y, z, yaw) of the dataset's state: the first vector feature, in
    ``observation.state``-first order, whose dimension names include those of ``STATE_DIMENSIONS``
    (renamed by ``seed_columns``); otherwise an InputError listing the candidates."""
    wanted = [column_names(cfg)[c] for c in STATE_DIMENSIONS]
    keys = sorted(features, key=lambda k: (k != "observation.state", k))
    candidates = []
    for key in keys:
        feat = features[key]
        if not isinstance(feat, dict) or feat.get("dtype") in ("video", "image", "string"):
            continue
        names = _dimension_names(feat)
        if names is None:
            continue
        candidates.append(f"{key} [{', '.join(names)}]")
        if all(w in names for w in wanted):
            return key, [names.index(w) for w in wanted]
    listed = "; ".join(candidates) or "none with dimension names"
    raise InputError(f"no feature has dimensions named {', '.join(wanted)} (features: {listed}); map other names "
                     "with randomize.seed_columns", info_path, "features")


def read_dataset_seeds(root: Path, cfg: RandomizeConfig) -> list[SeedLog]:
    """Every episode of a LeRobot dataset as a seed flight (state x, y, z, yaw by name; time from
    ``timestamp`` or ``seed_columns.time``; rows are frame indices)."""
    info = DatasetInfo.read(root, "seeds")
    info_path = info.info_path
    key, index = find_state_feature(info.features, cfg, info_path)
    time_column = cfg.seed_columns.get("time", DATASET_TIME)
    try:
        hf = open_dataset(root).hf_dataset.with_format("numpy")
        columns = set(hf.column_names)
        if time_column not in columns:
            raise InputError(f"the dataset has no time column {time_column!r} (columns: {', '.join(sorted(columns))})",
                             info_path, "features")
        state = np.asarray(hf[key], dtype=float)
        t = np.asarray(hf[time_column], dtype=float).reshape(-1)
        episode = np.asarray(hf["episode_index"], dtype=int).reshape(-1)
        frame = np.asarray(hf["frame_index"], dtype=int).reshape(-1)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - a dataset LeRobot cannot read is bad input, named by its folder
        raise InputError(f"cannot read the LeRobot dataset: {type(exc).__name__}: {exc}", root) from exc
    out = []
    for e in np.unique(episode):
        rows = np.flatnonzero(episode == e)
        s = state[rows][:, index]
        out.append(SeedLog(f"{root.name}:{int(e)}", root.name, root, int(e), t[rows], s[:, :3], s[:, 3], frame[rows]))
    if not out:
        raise InputError("the dataset has no episodes", root)
    return out


def read_seed_logs(source: SeedSource, cfg: RandomizeConfig) -> list[SeedLog]:
    """The seed flights of one source: one for a CSV, one per episode for a dataset."""
    if source.kind == "csv":
        return [read_csv_seed(source.path, cfg)]
    return read_dataset_seeds(source.path, cfg)


# ----------------------------------------------------------------------------- cleaning
@dataclass(frozen=True)
class CleanPath:
    """A seed log cleaned and resampled: ``t`` [K] (s, the log's clock, 1 / control_hz apart), ``p`` [K, 3]
    (m), ``yaw`` [K] (rad, unwrapped), ``v`` [K, 3] (m/s, central differences); ``kept`` / ``outliers``: the
    raw samples [., 3] kept and dropped (for pictures); ``report``: what was fixed."""

    t: np.ndarray
    p: np.ndarray
    yaw: np.ndarray
    v: np.ndarray
    kept: np.ndarray
    outliers: np.ndarray
    report: dict


def _running_median_window(dt: float, cfg: RandomizeConfig) -> int:
    w = max(5, int(round(cfg.seed_outlier_window_s / max(dt, 1e-9))))
    return w if w % 2 else w + 1


def clean_log(log: SeedLog, cfg: RandomizeConfig, control_hz: int) -> CleanPath:
    """Sort, drop repeated stamps and outliers, check gaps and jumps, resample at ``control_hz``, smooth
    (module docstring, steps 1-5). InputError naming the file and line / frame on a gap, jump or too few
    samples."""
    n_rows = len(log.t)
    order = np.argsort(log.t, kind="stable")
    reordered = int(np.sum(np.diff(log.t) < 0))
    t, p, yaw, rows = log.t[order], log.p[order], log.yaw[order], log.rows[order]
    log = SeedLog(log.name, log.file, log.source, log.episode, t, p, yaw, rows)
    fresh = np.r_[True, np.diff(t) > 0]
    duplicates = int(np.sum(~fresh))
    t, p, yaw, rows = t[fresh], p[fresh], yaw[fresh], rows[fresh]
    idx = np.flatnonzero(fresh)  # into the sorted log, for error locations
    if len(t) < MIN_SAMPLES:
        raise InputError(f"only {len(t)} distinct samples (at least {MIN_SAMPLES} needed)", log.source,
                         None if log.episode is None else f"episode {log.episode}")
    dt_median = float(np.median(np.diff(t)))
    w = _running_median_window(dt_median, cfg)
    yaw_u = np.unwrap(yaw)
    med_p = median_filter(p, size=(w, 1), mode="nearest")
    med_yaw = median_filter(yaw_u, size=w, mode="nearest")
    outlier = ((np.linalg.norm(p - med_p, axis=1) > cfg.seed_outlier_m)
               | (np.abs(geo.wrap_angle(yaw_u - med_yaw)) > np.deg2rad(cfg.seed_outlier_deg)))
    first_outlier = None
    if outlier.any():
        k = int(np.flatnonzero(outlier)[0])
        first_outlier = f"{log.where(idx[k])} (t = {t[k]:.3f} s)"
    keep = ~outlier
    outliers = p[outlier]
    t, p, yaw_u, med_p, idx = t[keep], p[keep], yaw_u[keep], med_p[keep], idx[keep]
    dts = np.diff(t)
    if len(t) < MIN_SAMPLES:
        raise InputError(f"only {len(t)} samples left after dropping {int(outlier.sum())} outliers", log.source,
                         None if log.episode is None else f"episode {log.episode}")
    long = np.flatnonzero(dts > cfg.seed_max_gap_s)
    if long.size:
        k = int(long[0])
        raise InputError(f"time gap of {dts[k]:.3f} s without samples after t = {t[k]:.3f} s (longer than "
                         f"randomize.seed_max_gap_s = {cfg.seed_max_gap_s} s)", log.source, log.where(idx[k + 1]))
    speed = np.linalg.norm(np.diff(med_p, axis=0), axis=1) / dts
    fast = np.flatnonzero(speed > cfg.seed_max_speed)
    if fast.size:
        k = int(fast[0])
        step = float(np.linalg.norm(med_p[k + 1] - med_p[k]))
        raise InputError(f"position jumps {step:.3f} m in {dts[k]:.3f} s at t = {t[k + 1]:.3f} s ({speed[k]:.1f} m/s, "
                         f"above randomize.seed_max_speed = {cfg.seed_max_speed} m/s)", log.source,
                         log.where(idx[k + 1]))
    gaps = dts > GAP_FACTOR * dt_median
    hz = float(control_hz)
    tu = t[0] + np.arange(int(np.floor((t[-1] - t[0]) * hz + 1e-9)) + 1) / hz
    pu = np.stack([np.interp(tu, t, p[:, i]) for i in range(3)], axis=1)
    yu = np.interp(tu, t, yaw_u)
    sigma = cfg.seed_smoothing_s * hz
    if sigma > 0:
        pu = gaussian_filter1d(pu, sigma, axis=0, mode="nearest")
        yu = gaussian_filter1d(yu, sigma, mode="nearest")
    vu = np.gradient(pu, 1.0 / hz, axis=0) if len(tu) > 1 else np.zeros_like(pu)
    report = {
        "rows": n_rows, "rate_hz": 1.0 / dt_median, "log_duration_s": float(log.t[-1] - log.t[0]),
        "rows_out_of_order": reordered, "duplicate_times": duplicates, "outliers": int(outlier.sum()),
        "first_outlier": first_outlier, "gaps_fixed": int(gaps.sum()),
        "longest_gap_s": float(dts[gaps].max()) if gaps.any() else 0.0, "median_window": w,
    }
    return CleanPath(tu, pu, yu, vu, p, outliers, report)


# ----------------------------------------------------------------------------- cutting
@dataclass(frozen=True)
class Segment:
    """The kept part of a cleaned path: sample indices ``start`` .. ``hover`` (inclusive) and the gate
    crossing (interpolated): ``crossing_time`` (s, log clock), ``crossing_point`` [3] and the unit direction
    of travel there ``crossing_direction`` [3]."""

    start: int
    hover: int
    crossing_time: float
    crossing_point: np.ndarray
    crossing_direction: np.ndarray


def _rest_runs(at_rest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(samples at rest up to and including k, samples at rest from k on), per sample."""
    back = np.zeros(len(at_rest), dtype=int)
    ahead = np.zeros(len(at_rest), dtype=int)
    for k in range(len(at_rest)):
        back[k] = back[k - 1] + 1 if at_rest[k] and k else int(at_rest[k])
    for k in range(len(at_rest) - 1, -1, -1):
        ahead[k] = (ahead[k + 1] + 1 if k + 1 < len(at_rest) else 1) if at_rest[k] else 0
    return back, ahead


def cut_segment(log: SeedLog, path: CleanPath, spec: SceneSpec, cfg: RandomizeConfig, radius: float,
                control_hz: int) -> Segment:
    """The segment from the last rest before the gate to the first rest after it (module docstring);
    InputError naming the file when there is no forward crossing inside the opening, no rest after it,
    or the kept path's sphere of ``radius`` touches the gate frame."""
    gate = spec.gate
    where = None if log.episode is None else f"episode {log.episode}"
    forward = [c for c in gate_crossings(gate, path.p) if c.forward]
    if not forward:
        raise InputError("the flight never crosses the gate plane along the gate normal (from before the gate to "
                         "past it)", log.source, where)
    c = forward[0]
    t_cross = float(path.t[c.index] + c.fraction * (path.t[c.index + 1] - path.t[c.index]))
    if c.clearance < 0:
        raw = log.where(int(np.argmin(np.abs(log.t - t_cross))))
        at = (f"lateral {c.lateral:+.3f} m, vertical {c.vertical:+.3f} m from the opening's centre, opening "
              f"{list(gate.opening)} m, at t = {t_cross:.3f} s")
        if clearances(spec, np.asarray(c.point)[None])["gate"][0] < 0:
            raise InputError(f"the flight passes through the gate frame: it crosses the gate plane on a frame bar "
                             f"({at})", log.source, raw)
        raise InputError(f"the flight crosses the gate plane outside the opening ({at})", log.source, raw)
    n_rest = max(1, int(round(cfg.seed_rest_s * control_hz)))
    speed = np.linalg.norm(path.v, axis=1)
    back, ahead = _rest_runs(speed < cfg.seed_rest_speed)
    before = np.flatnonzero(back[:c.index + 1] >= n_rest)
    start = int(before[-1]) if before.size else 0
    floor = REST_FLOOR * cfg.seed_rest_speed
    slow = np.flatnonzero(speed[start - back[start] + 1:start + 1] <= floor) if back[start] else np.zeros(0, int)
    if slow.size:  # back along the rest run to where the vehicle was still (the run-up starts there)
        start = int(start - back[start] + 1 + slow[-1])
    after = np.flatnonzero(ahead[c.index + 1:] >= n_rest)
    if not after.size:
        raise InputError(f"the flight does not come to rest after the gate (slower than randomize.seed_rest_speed = "
                         f"{cfg.seed_rest_speed} m/s for randomize.seed_rest_s = {cfg.seed_rest_s} s) before the log "
                         f"ends at t = {path.t[-1]:.3f} s", log.source, where)
    hover = int(c.index + 1 + after[0])
    slow = np.flatnonzero(speed[hover:hover + ahead[hover]] <= floor)
    if slow.size:  # on along the rest run to where the braking is over
        hover = int(hover + slow[0])
    seg = path.p[start:hover + 1]
    dense = densify(seg, 4)
    d_gate = clearances(spec, dense)["gate"]
    if d_gate.min() < radius:
        k = int(np.argmin(d_gate))
        t_hit = float(path.t[start] + k / 4 / control_hz)
        raw = int(np.argmin(np.abs(log.t - t_hit)))
        what = (f"passes through the gate frame ({-d_gate[k]:.3f} m inside it)" if d_gate[k] < 0 else
                f"comes within {d_gate[k]:.3f} m of the gate frame, closer than vehicle.radius = {radius} m")
        raise InputError(f"the flight {what} at t = {t_hit:.3f} s, point {np.round(dense[k], 3).tolist()}",
                         log.source, log.where(raw))
    direction = path.p[c.index + 1] - path.p[c.index]
    return Segment(start, hover, t_cross, np.asarray(c.point, dtype=float), direction / np.linalg.norm(direction))


# ----------------------------------------------------------------------------- the seed flight
@dataclass(frozen=True)
class SeedFlight:
    """A seed flight ready to draw rollouts around: its fitted reference and waypoints (times from the
    segment's start, s; world m; yaw rad unwrapped) and what was done to get there."""

    name: str
    file: str
    episode: int | None
    index: int
    """Its place in the run's list of seed flights."""
    source: Path
    path: CleanPath
    segment: Segment
    x0_nominal: np.ndarray
    """[10] the segment's start: position, velocity, level attitude at its yaw."""
    waypoints: np.ndarray
    """[M, 3]: start, path points, gate_entry, gate_crossing, gate_exit, ..., goal (the hover point)."""
    yaws: np.ndarray
    seed_times: np.ndarray
    """[M] the waypoints' times on the seed's clock, from the segment's start, s."""
    times: np.ndarray
    """[M] the reference's waypoint times after re-timing, s."""
    names: tuple[str, ...]
    along: np.ndarray = field(repr=False)
    """[K] each cleaned-path sample's distance from the gate plane along the gate normal, m."""
    reference: Reference = field(repr=False)
    report: dict = field(default_factory=dict)

    @property
    def start_yaw(self) -> float:
        return float(self.yaws[0])

    @property
    def goal(self) -> np.ndarray:
        return self.waypoints[-1]

    def label(self) -> dict:
        """What rollouts record in their draws (``seed_flight``)."""
        return {"name": self.name, "file": self.file, "episode": self.episode, "index": self.index}

    def retimed(self, seed_time: float) -> float:
        """A time on the seed's clock (from the segment start) mapped onto the re-timed reference's clock
        (piecewise linear between waypoints)."""
        return float(np.interp(seed_time, self.seed_times, self.times))

    def time_before_gate(self, s: float) -> float:
        """The seed-clock time (from the segment start) at which the path, before its crossing, is last at
        distance ``s`` (< 0) along the gate normal from the gate plane (clamped to the segment start)."""
        t0 = self.path.t[self.segment.start]
        ts = self.path.t[self.segment.start:self.segment.hover + 1] - t0
        along = self.along[self.segment.start:self.segment.hover + 1]
        before = ts <= self.segment.crossing_time - t0
        below = np.flatnonzero(before & (along <= s))
        if not below.size:
            return 0.0
        k = int(below[-1])
        if k + 1 >= len(ts) or along[k + 1] == along[k]:
            return float(ts[k])
        f = (s - along[k]) / (along[k + 1] - along[k])
        return float(ts[k] + np.clip(f, 0.0, 1.0) * (ts[k + 1] - ts[k]))


def _path_at(path: CleanPath, t: float) -> tuple[np.ndarray, float]:
    """Position [3] and yaw (linear interpolation) of the cleaned path at log time ``t``."""
    return (np.array([np.interp(t, path.t, path.p[:, i]) for i in range(3)]), float(np.interp(t, path.t, path.yaw)))


def _last_time_at(ts: np.ndarray, along: np.ndarray, s: float, until: float) -> float | None:
    """The last time <= ``until`` at which ``along`` rises through ``s`` (interpolated), or None."""
    k = np.flatnonzero((along[:-1] < s) & (along[1:] >= s) & (ts[1:] <= until + 1e-9))
    if not k.size:
        return None
    k = int(k[-1])
    return float(ts[k] + (s - along[k]) / (along[k + 1] - along[k]) * (ts[k + 1] - ts[k]))


def _first_time_at(ts: np.ndarray, along: np.ndarray, s: float, after: float) -> float | None:
    k = np.flatnonzero((along[:-1] < s) & (along[1:] >= s) & (ts[:-1] >= after - 1e-9))
    if not k.size:
        return None
    k = int(k[0])
    return float(ts[k] + (s - along[k]) / (along[k + 1] - along[k]) * (ts[k + 1] - ts[k]))


def initial_waypoint_times(path: CleanPath, seg: Segment, spec: SceneSpec,
                           cfg: RandomizeConfig) -> list[tuple[float, str]]:
    """(log time, name) of the first fit waypoints: start, every ``seed_waypoint_spacing`` of arc length
    (not within half a spacing of the fixed ones), gate entry / crossing / exit, hover."""
    ts = path.t[seg.start:seg.hover + 1]
    ps = path.p[seg.start:seg.hover + 1]
    along = (ps - np.asarray(spec.gate.center, dtype=float)) @ spec.gate.normal
    fixed = [(float(ts[0]), "start")]
    entry = _last_time_at(ts, along, -cfg.crossing_lead, seg.crossing_time)
    if entry is not None and entry > ts[0]:
        fixed.append((entry, "gate_entry"))
    fixed.append((seg.crossing_time, "gate_crossing"))
    exit_ = _first_time_at(ts, along, cfg.crossing_lead, seg.crossing_time)
    if exit_ is not None and exit_ < ts[-1]:
        fixed.append((exit_, "gate_exit"))
    fixed.append((float(ts[-1]), "goal"))
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(ps, axis=0), axis=1))]
    fixed_arc = np.interp([t for t, _ in fixed], ts, arc)
    spacing = cfg.seed_waypoint_spacing
    out = list(fixed)
    for a in np.arange(spacing, arc[-1], spacing):
        if np.min(np.abs(fixed_arc - a)) >= 0.5 * spacing:
            out.append((float(np.interp(a, arc, ts)), "path"))
    return sorted(out)


def fit_reference(log: SeedLog, path: CleanPath, seg: Segment, spec: SceneSpec, cfg: RandomizeConfig,
                  dynamics: DynamicsConfig) -> tuple:
    """The min-snap reference through waypoints on the seed path (module docstring, "Fitting"). Returns
    (x0_nominal, waypoints, yaws, seed_times, names, reference, deviation [segment samples])."""
    where = None if log.episode is None else f"episode {log.episode}"
    t0 = float(path.t[seg.start])
    ps = path.p[seg.start:seg.hover + 1]
    ts = path.t[seg.start:seg.hover + 1]
    yaw_shift = 2 * np.pi * np.round((path.yaw[seg.start] - geo.wrap_angle(path.yaw[seg.start])) / (2 * np.pi))
    chosen = initial_waypoint_times(path, seg, spec, cfg)
    x0 = np.concatenate([ps[0], path.v[seg.start], geo.quat_from_yaw(float(path.yaw[seg.start] - yaw_shift))])
    min_dt = 1.5 / dynamics.control_hz
    while True:
        times = np.array([t for t, _ in chosen])
        pts = [(ps[0], float(path.yaw[seg.start])) if name == "start" else
               (seg.crossing_point, _path_at(path, t)[1]) if name == "gate_crossing" else _path_at(path, t)
               for t, name in chosen]
        waypoints = np.array([p for p, _ in pts])
        yaws = np.array([y for _, y in pts]) - yaw_shift
        reference = plan_reference(waypoints, yaws, dynamics, x0=x0, times=times - t0)
        if not reference.feasible:
            raise InputError(f"no dynamically feasible reference through the flight ({len(chosen)} waypoints): "
                             f"{reference.reason}", log.source, where)
        deviation = path_deviation(ps, reference.x[:, POSITION])
        worst = int(np.argmax(deviation))
        if deviation[worst] <= cfg.seed_fit_tolerance:
            break
        if len(chosen) >= cfg.seed_max_waypoints:
            raise InputError(f"the reference still deviates {deviation[worst]:.3f} m from the flight at t = "
                             f"{ts[worst]:.3f} s with randomize.seed_max_waypoints = {cfg.seed_max_waypoints} "
                             f"waypoints (randomize.seed_fit_tolerance = {cfg.seed_fit_tolerance} m)", log.source,
                             where)
        if np.min(np.abs(times - ts[worst])) < min_dt:
            raise InputError(f"the reference deviates {deviation[worst]:.3f} m from the flight at t = "
                             f"{ts[worst]:.3f} s, next to a waypoint: the path is too sharp to fit within "
                             f"randomize.seed_fit_tolerance = {cfg.seed_fit_tolerance} m", log.source, where)
        chosen = sorted(chosen + [(float(ts[worst]), "path")])
    names = tuple(name for _, name in chosen)
    return x0, waypoints, yaws, times - t0, names, reference, deviation


def build_seed_flight(log: SeedLog, index: int, spec: SceneSpec, cfg: RandomizeConfig,
                      dynamics: DynamicsConfig) -> SeedFlight:
    """Clean, cut and fit one seed log (module docstring); InputError naming its file when it cannot be."""
    radius = dynamics.vehicle.radius
    where = None if log.episode is None else f"episode {log.episode}"
    path = clean_log(log, cfg, dynamics.control_hz)
    seg = cut_segment(log, path, spec, cfg, radius, dynamics.control_hz)
    gate = spec.gate
    s_start = float(gate.to_gate(path.p[seg.start])[0])
    if cfg.recovery_prob > 0 and -s_start <= cfg.recovery_approach + cfg.crossing_lead:
        raise InputError(f"the kept flight starts {-s_start:.2f} m before the gate plane: recovery waypoints "
                         f"(randomize.recovery_approach = {cfg.recovery_approach} m before it, then "
                         f"randomize.crossing_lead = {cfg.crossing_lead} m to the entry) would lie behind its start",
                         log.source, where)
    x0, waypoints, yaws, seed_times, names, reference, deviation = fit_reference(log, path, seg, spec, cfg, dynamics)
    goal = check_goal(spec, waypoints[-1], radius)
    if not goal.accepted:
        raise InputError(f"the flight hovers at {np.round(waypoints[-1], 3).tolist()}, too close to the room's "
                         f"shell for a vehicle of radius {radius} m ({goal.metrics})", log.source, where)
    verdict = check_path(spec, reference.x[:, POSITION], dynamics.vehicle, cfg)
    if not verdict.accepted:
        raise InputError(f"the reference fitted to the flight fails the path check ({verdict.reason}); every rollout "
                         "around it would be rejected", log.source, where)
    off = gate.to_gate(seg.crossing_point)
    duration = float(seed_times[-1])
    report = {
        "name": log.name, "file": log.file, "episode": log.episode, "index": index, **path.report,
        "segment_s": [float(path.t[seg.start]), float(path.t[seg.hover])], "segment_duration_s": duration,
        "segment_samples": int(seg.hover - seg.start + 1),
        "start": path.p[seg.start].tolist(), "hover": path.p[seg.hover].tolist(),
        "crossing_point": seg.crossing_point.tolist(), "crossing_offset": [float(off[1]), float(off[2])],
        "crossing_time_s": float(seg.crossing_time - path.t[seg.start]),
        "waypoints": len(names), "max_deviation_m": float(deviation.max()),
        "rms_deviation_m": float(np.sqrt(np.mean(deviation ** 2))), "retimes": int(reference.retimes),
        "reference_duration_s": float(reference.waypoint_times[-1]),
        "retime_stretch": float(reference.waypoint_times[-1] / duration) if duration > 0 else 1.0,
        "reference_note": reference.reason,
    }
    return SeedFlight(log.name, log.file, log.episode, index, log.source, path, seg, x0, waypoints, yaws, seed_times,
                      np.asarray(reference.waypoint_times, dtype=float), names, gate.to_gate(path.p)[:, 0],
                      reference, report)


# ----------------------------------------------------------------------------- loading, per run
_CACHE: dict[str, tuple[SeedFlight, ...]] = {}


def _cache_key(cfg: RandomizeConfig, dynamics: DynamicsConfig, spec: SceneSpec, sources: list[SeedSource]) -> str:
    files = [(str(f.resolve()), f.stat().st_mtime_ns, f.stat().st_size) for s in sources for f in s.files()
             if f.is_file()]
    values = (dynamics.control_hz, dynamics.vehicle, dynamics.reference, cfg, spec.values())
    return json.dumps([files, to_jsonable(values)], sort_keys=True, default=str)


def load_seed_flights(seeds: str | list[str] | None, spec: SceneSpec, cfg: RandomizeConfig,
                      dynamics: DynamicsConfig) -> tuple[SeedFlight, ...]:
    """The run's seed flights (``seeds``: as `seed_paths` takes them), cleaned, cut and fitted (empty: none
    configured, the scene's course is the nominal). Kept per process for unchanged files and config.
    InputError naming the file on bad input."""
    sources = seed_sources(seeds, spec)
    if not sources:
        return ()
    key = _cache_key(cfg, dynamics, spec, sources)
    if key not in _CACHE:
        logs = [log for source in sources for log in read_seed_logs(source, cfg)]
        _CACHE.clear()
        _CACHE[key] = tuple(build_seed_flight(log, i, spec, cfg, dynamics) for i, log in enumerate(logs))
    return _CACHE[key]


def seed_for_attempt(flights: tuple[SeedFlight, ...], attempt_index: int, rollouts_per_seed: int) -> SeedFlight | None:
    """The seed flight attempt ``attempt_index`` flies around: ``(k // rollouts_per_seed) mod n`` (None: none)."""
    if not flights:
        return None
    return flights[(int(attempt_index) // int(rollouts_per_seed)) % len(flights)]


def seed_report_line(report: dict) -> str:
    """One line per seed flight for the ``seeds`` command: samples, duration, fixes, segment, deviation, re-timing."""
    first = f" (first {report['first_outlier']})" if report["first_outlier"] else ""
    fixes = (f"{report['rows_out_of_order']} rows out of order, {report['duplicate_times']} repeated times, "
             f"{report['outliers']} outliers{first}"
             + f", {report['gaps_fixed']} gaps interpolated"
             + (f" (longest {report['longest_gap_s']:.3f} s)" if report["gaps_fixed"] else ""))
    lo, hi = report["segment_s"]
    lat, ver = report["crossing_offset"]
    note = f"; {report['reference_note']}" if report.get("reference_note") else ""
    return (f"seed {report['index']} {report['name']}: {report['rows']} samples at {report['rate_hz']:.0f} Hz over "
            f"{report['log_duration_s']:.2f} s; fixed: {fixes}; kept t = {lo:.2f}-{hi:.2f} s "
            f"({report['segment_duration_s']:.2f} s); gate crossed at lateral {lat:+.3f}, vertical {ver:+.3f} m; "
            f"reference: {report['waypoints']} waypoints, max deviation {report['max_deviation_m']:.3f} m "
            f"(rms {report['rms_deviation_m']:.3f}), {report['retimes']} re-timings "
            f"({report['reference_duration_s']:.2f} s, x{report['retime_stretch']:.2f}){note}")


def seed_summary(flights: tuple[SeedFlight, ...]) -> list[dict[str, Any]]:
    """The reports of the seed flights (JSON values)."""
    return [to_jsonable(f.report) for f in flights]
