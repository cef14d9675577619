"""The dataset schema: keys, LeRobot features, and the state / action definition.

Default layout (docs/dataset.md; the 4-DoF-plus-gripper space of the real teleoperation data):

- ``state[k]`` float32 [7] = x, y, z (world metres), yaw (rad, (-pi, pi]) of the flown state
  at the frame instant ``t_k = k / fps``, 0, 0, gripper aperture in [0, 1] (1 = open);
- ``action[k]`` float32 [7] = ``setpoint_{k+1} - state_k`` for x, y, z and yaw (wrapped into
  [-pi, pi)), 0, 0, gripper command in [-1, 1] (+1 = close) at index 6. The setpoint of
  frame k+1 is the flown state at the next frame instant, so the motion part of the
  action equals the state difference exactly; the last frame's motion action is 0.

In general a `DatasetSchema` says, per dimension, which quantity of the vocabulary
(`airvla_synth.export.names`: x, y, z, roll, pitch, yaw, gripper, pad) it holds, and what the
action means:

- ``delta``: motion dimensions ``setpoint_{k+1} - state_k`` (angles wrapped), 0 for the last
  frame; the gripper dimension is the gripper command;
- ``absolute``: motion dimensions ``setpoint_{k+1}`` itself (angles in (-pi, pi]), the last
  frame's own state for the last frame; the gripper dimension is the next frame's aperture.

One step of that mapping, setpoint -> action, is `actions_for_setpoints` (the export's actions are
it applied to the flown frames); its inverse, action -> setpoint, is `setpoints_from_actions`, what the
closed-loop env (`airvla_synth.sim`) executes a policy's action with.

Roll, pitch and yaw are the ZYX Euler angles of the flown attitude. Gripper values are mapped
linearly into the dimension's range (aperture 0..1 -> lo..hi; command -1..+1 -> lo..hi): the
native ranges by default, a matched dataset's observed ranges (``meta/stats.json``) otherwise.

``export.match=<root>`` (`dataset_schema`) takes a LeRobot dataset's schema: its fps, features
(keys, dtypes, shapes, names, in its order), codec and pixel format and robot type; state and action
dimensions are mapped by name, cameras by ``export.cameras`` (every image key of the dataset must be
written, and nothing else), the action meaning is ``export.action`` or, with "auto", what the
dataset's own data fit (`airvla_synth.export.action_meaning`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from airvla_synth import geometry as geo
from airvla_synth.errors import InputError
from airvla_synth.export.action_meaning import MEANINGS, ActionInference, infer_action_meaning
from airvla_synth.export.config import LAYOUTS, ExportConfig
from airvla_synth.export.dataset_info import DatasetInfo, feature_range, read_columns
from airvla_synth.export.names import ANGLES, MOTION, map_names
from airvla_synth.scene.cameras import CAMERA_NAMES, ImageSize

STATE_NAMES = ("x", "y", "z", "yaw", "pad_0", "pad_1", "gripper_aperture")
ACTION_NAMES = ("dx", "dy", "dz", "dyaw", "pad_0", "pad_1", "gripper_command")
ABSOLUTE_ACTION_NAMES = ("x", "y", "z", "yaw", "pad_0", "pad_1", "gripper_aperture")
"""Action names of the default layout with ``export.action=absolute``."""
STATE_DIM = len(STATE_NAMES)
DEFAULT_QUANTITIES = ("x", "y", "z", "yaw", "pad", "pad", "gripper")

APERTURE_RANGE = (0.0, 1.0)
"""Native gripper aperture (0 closed, 1 open)."""
COMMAND_RANGE = (-1.0, 1.0)
"""Native gripper command (+1 = close)."""
VIDEO_NAMES = ["height", "width", "channels"]
VECTOR_DTYPES = ("float32", "float64")

STATE_KEYS = ("observation.state", "state")
ACTION_KEYS = ("action", "actions")
"""Keys a matched dataset's state / action may have (unless ``export.keys`` renames them)."""


@dataclass(frozen=True)
class DatasetKeys:
    """The dataset key of each written camera and of the state and action."""

    images: dict[str, str]
    state: str
    action: str

    @staticmethod
    def from_config(export: ExportConfig) -> DatasetKeys:
        """The canonical keys renamed by the layout's table (`export.config.LAYOUTS`), then by ``export.keys``
        (canonical airvla key -> name), then each camera's by ``export.cameras`` (camera -> key; null leaves
        the camera out). Cameras in `CAMERA_NAMES` order."""
        rename = {**LAYOUTS[export.layout], **export.keys}
        images = {c: rename.get(f"observation.images.{c}", f"observation.images.{c}") for c in CAMERA_NAMES}
        images = {c: export.cameras.get(c, k) for c, k in images.items()}
        return DatasetKeys(images={c: k for c, k in images.items() if k is not None},
                           state=rename.get("observation.state", "observation.state"),
                           action=rename.get("action", "action"))


@dataclass(frozen=True)
class VectorLayout:
    """A state or action vector: per dimension its name and quantity; its dtype; the range the
    gripper dimension's values span (``gripper_range``: what aperture 0..1, or command -1..1, maps to)."""

    names: tuple[str, ...]
    quantities: tuple[str, ...]
    dtype: str = "float32"
    gripper_range: tuple[float, float] = APERTURE_RANGE

    def feature(self) -> dict:
        return {"dtype": self.dtype, "shape": (len(self.names),), "names": list(self.names)}


@dataclass(frozen=True)
class DatasetSchema:
    """What the export writes: keys, image sizes, the state and action vectors and the action meaning.

    ``video_features``: image key -> LeRobot feature (dtype, shape, names); ``source``: the matched
    dataset root (None: the default layout); ``inference``: what the matched data say of the action
    meaning; ``meaning_note``: how ``action_meaning`` was chosen.
    """

    keys: DatasetKeys
    image_sizes: dict[str, ImageSize]
    video_features: dict[str, dict]
    state: VectorLayout
    action: VectorLayout
    action_meaning: str
    meaning_note: str = ""
    source: str | None = None
    inference: ActionInference | None = None
    order: tuple[str, ...] = field(default=())
    """Feature keys in the order they are declared."""

    @property
    def cameras(self) -> tuple[str, ...]:
        """The written cameras."""
        return tuple(self.keys.images)

    def features(self) -> dict[str, dict]:
        """LeRobot ``features`` (without the bookkeeping columns LeRobot adds)."""
        out = dict(self.video_features)
        out[self.keys.state] = self.state.feature()
        out[self.keys.action] = self.action.feature()
        return {k: out[k] for k in self.order} if self.order else out

    def state_and_action(self, p: np.ndarray, q: np.ndarray, aperture: np.ndarray,
                         command: np.ndarray, setpoint: np.ndarray | None = None,
                         hold_last: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """State [F, Ds] and action [F, Da] (the schema's dtypes) of the flown frames: positions ``p``
        [F, 3] (world, m), attitudes ``q`` [F, 4] (unit q_WB, w x y z), gripper aperture [F] in
        [0, 1] and command [F] in [-1, 1]; ``setpoint`` [F, 4] the executed frame commands (x, y, z, yaw);
        ``hold_last`` (`actions_from_flown`)."""
        return state_and_action(p, q, aperture, command, self.state, self.action, self.action_meaning,
                                setpoint=setpoint, hold_last=hold_last)

    def state_at(self, p: np.ndarray, q: np.ndarray, aperture: np.ndarray) -> np.ndarray:
        """State [F, Ds] (the state's dtype) of frames at ``p`` [F, 3], ``q`` [F, 4] with gripper ``aperture`` [F]
        (the state half of `state_and_action`)."""
        return state_from_flown(flown_quantities(p, q, self.state.quantities), aperture, self.state)

    def pose_at(self, p: np.ndarray, q: np.ndarray) -> dict[str, np.ndarray]:
        """The motion quantities [F] of frames at ``p`` / ``q`` as this schema's state holds them
        (`pose_quantities`): what its actions are relative to."""
        return pose_quantities(p, q, self.state.dtype)

    def actions_for_setpoints(self, now: dict[str, np.ndarray], setpoint: dict[str, np.ndarray]) -> np.ndarray:
        """Actions [F, Da] naming ``setpoint`` from ``now`` (`actions_for_setpoints` with this schema's action
        vector and meaning)."""
        return actions_for_setpoints(now, setpoint, self.action, self.action_meaning)

    def setpoints_from_actions(self, now: dict[str, np.ndarray], action: np.ndarray) -> dict[str, np.ndarray]:
        """The setpoints that actions [F, Da] name from ``now`` (`setpoints_from_actions`: the inverse)."""
        return setpoints_from_actions(now, action, self.action, self.action_meaning)

    def summary(self) -> dict:
        """JSON values for reports and stage digests."""
        return {"source": self.source, "action": self.action_meaning, "action_note": self.meaning_note,
                "state": {"key": self.keys.state, "names": list(self.state.names),
                          "quantities": list(self.state.quantities), "dtype": self.state.dtype,
                          "gripper_range": list(self.state.gripper_range)},
                "action_vector": {"key": self.keys.action, "names": list(self.action.names),
                                  "quantities": list(self.action.quantities), "dtype": self.action.dtype,
                                  "gripper_range": list(self.action.gripper_range)},
                "cameras": dict(self.keys.images), "image_sizes": {c: str(s) for c, s in self.image_sizes.items()},
                "inference": dataclasses.asdict(self.inference) if self.inference else None}

    def describe(self) -> str:
        """One line: where the schema comes from and the action meaning."""
        head = f"schema of {self.source}" if self.source else "default schema"
        return f"{head}; action {self.action_meaning} ({self.meaning_note})"


# ----------------------------------------------------------------------------- state and action
def _heading(angle: np.ndarray) -> np.ndarray:
    """Angles in (-pi, pi] (wrap_angle maps to [-pi, pi))."""
    a = geo.wrap_angle(angle)
    a[a <= -np.pi + 1e-12] = np.pi
    return a


def flown_quantities(p: np.ndarray, q: np.ndarray, needed: tuple[str, ...] = MOTION) -> dict[str, np.ndarray]:
    """The motion quantities [F] (float64) of frames at positions ``p`` [F, 3] and attitudes ``q`` [F, 4];
    angles in (-pi, pi]. Only the ``needed`` ones are computed (roll / pitch only when asked for)."""
    p = np.asarray(p, dtype=float).reshape(-1, 3)
    out = {"x": p[:, 0], "y": p[:, 1], "z": p[:, 2]}
    q = np.asarray(q, dtype=float).reshape(len(p), 4)
    out["yaw"] = _heading(geo.yaw_from_quat(q))
    if "roll" in needed or "pitch" in needed:
        roll, pitch, _ = geo.euler_zyx_from_quat(q)
        out["roll"], out["pitch"] = _heading(roll), pitch
    return out


def _rescale(values: np.ndarray, src: tuple[float, float], dst: tuple[float, float]) -> np.ndarray:
    """Linear map of ``values`` from range ``src`` onto ``dst`` (unchanged when they are equal)."""
    if tuple(src) == tuple(dst):
        return values
    return dst[0] + (values - src[0]) * (dst[1] - dst[0]) / (src[1] - src[0])


def state_from_flown(flown: dict[str, np.ndarray], aperture: np.ndarray, layout: VectorLayout) -> np.ndarray:
    """State [F, D] of ``layout`` from `flown_quantities` and the gripper aperture [F] in [0, 1]."""
    n = len(flown["x"])
    state = np.zeros((n, len(layout.quantities)), dtype=np.float64)
    gripper = _rescale(np.clip(np.asarray(aperture, dtype=float).reshape(n), 0.0, 1.0), APERTURE_RANGE,
                       layout.gripper_range)
    for j, quantity in enumerate(layout.quantities):
        if quantity in MOTION:
            state[:, j] = flown[quantity]
        elif quantity == "gripper":
            state[:, j] = gripper
    return state.astype(layout.dtype)


def pose_quantities(p: np.ndarray, q: np.ndarray, state_dtype: str = "float32",
                    needed: tuple[str, ...] = MOTION) -> dict[str, np.ndarray]:
    """The motion quantities [F] (float64) of frames at ``p`` [F, 3] / ``q`` [F, 4] as a state of
    ``state_dtype`` holds them (`flown_quantities` rounded to that dtype): what an action is relative to."""
    flown = flown_quantities(p, q, needed)
    return {k: v.astype(state_dtype).astype(np.float64) for k, v in flown.items()}


def actions_for_setpoints(now: dict[str, np.ndarray], setpoint: dict[str, np.ndarray], layout: VectorLayout,
                          meaning: str) -> np.ndarray:
    """Action [F, D] of ``layout`` naming ``setpoint`` from ``now`` (the forward mapping, one row per frame).

    ``now``: the motion quantities [F] of the frames as the state holds them (`pose_quantities`);
    ``setpoint``: the commanded motion quantities [F] and ``"gripper"`` [F] in the meaning's native
    range (delta: the command in [-1, 1], +1 = close; absolute: the aperture in [0, 1], 1 = open).
    Motion dimensions: ``setpoint - now`` in float64 (angles wrapped into [-pi, pi)) for "delta",
    ``setpoint`` for "absolute"; the gripper dimension is mapped linearly onto ``layout.gripper_range``;
    pads are 0. `setpoints_from_actions` inverts it.
    """
    if meaning not in MEANINGS:
        raise ValueError(f"unknown action meaning {meaning!r} (meanings: {', '.join(MEANINGS)})")
    n = len(next(iter(setpoint.values())))
    action = np.zeros((n, len(layout.quantities)), dtype=np.float64)
    for j, quantity in enumerate(layout.quantities):
        if quantity in MOTION:
            target = np.asarray(setpoint[quantity], dtype=np.float64).reshape(n)
            if meaning == "delta":
                d = target - np.asarray(now[quantity], dtype=np.float64).reshape(n)
                action[:, j] = geo.wrap_angle(d) if quantity in ANGLES else d
            else:
                action[:, j] = target
        elif quantity == "gripper":
            native = COMMAND_RANGE if meaning == "delta" else APERTURE_RANGE
            value = np.clip(np.asarray(setpoint["gripper"], dtype=float).reshape(n), *native)
            action[:, j] = _rescale(value, native, layout.gripper_range)
    return action.astype(layout.dtype)


def setpoints_from_actions(now: dict[str, np.ndarray], action: np.ndarray, layout: VectorLayout,
                           meaning: str) -> dict[str, np.ndarray]:
    """The setpoints [F] that actions [F, D] of ``layout`` name from ``now`` (the inverse of
    `actions_for_setpoints`): every motion quantity of ``now`` (the ones the action does not hold stay where
    they are), angles within pi of ``now`` (no spins), and ``"gripper"`` in the meaning's native range,
    clipped to it (absent when the action has no gripper dimension). Pads are ignored."""
    if meaning not in MEANINGS:
        raise ValueError(f"unknown action meaning {meaning!r} (meanings: {', '.join(MEANINGS)})")
    a = np.asarray(action).astype(np.float64)
    a = a.reshape(-1, len(layout.quantities))
    out = {k: np.asarray(v, dtype=np.float64).reshape(len(a)).copy() for k, v in now.items()}
    for j, quantity in enumerate(layout.quantities):
        if quantity in MOTION:
            base = out[quantity]
            if meaning == "delta":
                out[quantity] = base + a[:, j]
            elif quantity in ANGLES:
                out[quantity] = base + geo.wrap_angle(a[:, j] - base)
            else:
                out[quantity] = a[:, j].copy()
        elif quantity == "gripper":
            native = COMMAND_RANGE if meaning == "delta" else APERTURE_RANGE
            out["gripper"] = np.clip(_rescale(a[:, j], layout.gripper_range, native), *native)
    return out


def actions_from_flown(flown: dict[str, np.ndarray], aperture: np.ndarray, command: np.ndarray,
                       layout: VectorLayout, meaning: str, state_dtype: str = "float32",
                       setpoint: np.ndarray | None = None, hold_last: bool = True) -> np.ndarray:
    """Action [F, D] of ``layout`` with ``meaning`` ("delta" | "absolute", module docstring).

    The setpoint of frame k is the frame command executed from it, ``setpoint[k]`` [4] (x, y, z, yaw: what the
    low-level controller was asked to reach one frame later, `dynamics.executor`), for x, y, z and yaw; roll and
    pitch (which the controller does not track) and, without ``setpoint``, every motion quantity are the
    flown state of frame k+1 (the last frame's its own). ``hold_last``: the last frame's x, y, z and yaw are its
    own stored pose whatever ``setpoint`` says (a flight's last frame, from which no command was flown); False
    when ``setpoint[-1]`` is a command given from it (a DAgger label). The gripper is the command of frame k
    (delta) or the aperture of frame k+1 (absolute). Through `actions_for_setpoints`, from the flown quantities
    rounded to ``state_dtype`` (what the state holds), differences in float64.
    """
    n = len(flown["x"])
    now = {q: flown[q].astype(state_dtype).astype(np.float64) for q in MOTION if q in flown}
    target = {q: np.concatenate([v[1:], v[-1:]]) for q, v in now.items()}
    if setpoint is not None:
        sp = np.asarray(setpoint, dtype=np.float64).reshape(n, 4)
        for j, q in enumerate(("x", "y", "z", "yaw")):
            if q in target:
                target[q] = geo.wrap_angle(sp[:, j]) if q == "yaw" else sp[:, j].copy()
                if hold_last:  # no command follows the last frame: it holds its own (stored) pose
                    target[q][-1] = now[q][-1]
    if meaning == "delta":
        target["gripper"] = np.asarray(command, dtype=float).reshape(n)
    else:
        a = np.clip(np.asarray(aperture, dtype=float).reshape(n), 0.0, 1.0)
        target["gripper"] = np.concatenate([a[1:], a[-1:]])
    return actions_for_setpoints(now, target, layout, meaning)


DEFAULT_STATE = VectorLayout(STATE_NAMES, DEFAULT_QUANTITIES)
DEFAULT_ACTION = VectorLayout(ACTION_NAMES, DEFAULT_QUANTITIES, gripper_range=COMMAND_RANGE)
"""The default layout's vectors (delta actions)."""


def state_and_action(p: np.ndarray, q: np.ndarray, aperture: np.ndarray, command: np.ndarray,
                     state: VectorLayout = DEFAULT_STATE, action: VectorLayout = DEFAULT_ACTION,
                     meaning: str = "delta", setpoint: np.ndarray | None = None,
                     hold_last: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """State [F, Ds] and action [F, Da] (the layouts' dtypes) of the flown frames: positions ``p``
    [F, 3] (world, m), attitudes ``q`` [F, 4] (unit q_WB, w x y z), gripper aperture [F] in [0, 1]
    and command [F] in [-1, 1]; ``meaning`` "delta" or "absolute"; ``setpoint`` [F, 4]: the frame commands
    executed from each frame (x, y, z, yaw), ``hold_last`` (`actions_from_flown`)."""
    flown = flown_quantities(p, q, state.quantities + action.quantities)
    return (state_from_flown(flown, aperture, state),
            actions_from_flown(flown, aperture, command, action, meaning, state.dtype, setpoint=setpoint,
                               hold_last=hold_last))


# ----------------------------------------------------------------------------- the schema
def default_schema(export: ExportConfig, size: ImageSize) -> DatasetSchema:
    """The ``export.layout`` schema: three cameras at ``size``, state / action of the module docstring."""
    keys = DatasetKeys.from_config(export)
    meaning = "absolute" if export.action == "absolute" else "delta"
    video = {keys.images[c]: {"dtype": "video", "shape": size.shape, "names": list(VIDEO_NAMES)}
             for c in keys.images}
    note = "export.action" if export.action != "auto" else "export.action=auto without export.match: delta"
    action = DEFAULT_ACTION if meaning == "delta" else VectorLayout(ABSOLUTE_ACTION_NAMES, DEFAULT_QUANTITIES)
    return DatasetSchema(keys=keys, image_sizes={c: size for c in keys.images}, video_features=video,
                         state=DEFAULT_STATE, action=action, action_meaning=meaning, meaning_note=note)


@dataclass(frozen=True)
class MatchedLayout:
    """What a matched dataset's info.json fixes (read without its data): keys, image sizes and
    features, the state / action names mapped to quantities, dtypes, feature order."""

    info: DatasetInfo
    keys: DatasetKeys
    image_sizes: dict[str, ImageSize]
    video_features: dict[str, dict]
    state: VectorLayout
    action: VectorLayout

    @property
    def image_size(self) -> ImageSize:
        """The size the run renders at: the downward camera's (the gripper library's), else the first's."""
        return self.image_sizes.get("downward") or next(iter(self.image_sizes.values()))


def _vector_key(info: DatasetInfo, export: ExportConfig, canonical: str, candidates: tuple[str, ...]) -> str:
    if canonical in export.keys:
        key = export.keys[canonical]
        if key not in info.features:
            raise InputError(f"export.keys renames {canonical} to {key!r}, which the dataset does not have "
                             f"(features: {', '.join(info.features)})", info.info_path, f"export.keys.{canonical}")
        return key
    for key in candidates:
        if key in info.features:
            return key
    raise InputError(f"no {' / '.join(candidates)} feature (features: {', '.join(info.features)}); name it with "
                     f"export.keys.{canonical}=<key>", info.info_path, "features")


def _vector(info: DatasetInfo, key: str, export: ExportConfig) -> VectorLayout:
    dtype = info.features[key].get("dtype")
    if dtype not in VECTOR_DTYPES:
        raise InputError(f"{key}: dtype {dtype!r} cannot be written (dtypes: {', '.join(VECTOR_DTYPES)})",
                         info.info_path, f"features.{key}.dtype")
    names = info.vector_names(key)
    quantities = map_names(names, export.names, key, info.info_path, f"features.{key}.names")
    return VectorLayout(tuple(names), quantities, dtype)


@functools.lru_cache(maxsize=16)
def _read_info(root: str, mtime_ns: int) -> DatasetInfo:
    return DatasetInfo.read(root)


def read_matched_info(root: str | Path) -> DatasetInfo:
    """`DatasetInfo.read`, cached while ``meta/info.json`` is unchanged."""
    path = Path(root) / "meta" / "info.json"
    try:
        mtime = path.stat().st_mtime_ns
    except OSError:
        mtime = -1
    return _read_info(str(Path(root).resolve()), mtime)


def matched_layout(export: ExportConfig) -> MatchedLayout:
    """Read ``export.match``'s info.json and map it (InputError naming the file and what does not map):
    every image key to a camera, state and action names to quantities; features the synthesis cannot
    write are an error."""
    info = read_matched_info(export.match)
    state_key = _vector_key(info, export, "observation.state", STATE_KEYS)
    action_key = _vector_key(info, export, "action", ACTION_KEYS)
    stored = [k for k, f in info.features.items() if f.get("dtype") == "image"]
    if stored:
        raise InputError(f"image features stored as images, not video: {stored}; only video features can be "
                         f"written", info.info_path, "features")
    other = [k for k in info.features if k not in info.video_keys and k not in (state_key, action_key)]
    if other:
        raise InputError(f"features the synthesis cannot produce: {other} (it writes video cameras, "
                         f"{state_key} and {action_key})", info.info_path, "features")
    wanted = DatasetKeys.from_config(export).images
    unmapped = [k for k in info.video_keys if k not in wanted.values()]
    extra = {c: k for c, k in wanted.items() if k not in info.video_keys}
    if unmapped or extra:
        parts = []
        if unmapped:
            parts.append(f"dataset image keys no camera is mapped to: {unmapped}")
        if extra:
            parts.append("cameras mapped to keys the dataset does not have: "
                         + ", ".join(f"{c} -> {k}" for c, k in extra.items()))
        raise InputError("; ".join(parts) + f" (the dataset's image keys: {info.video_keys}); set "
                         f"export.cameras.<forward|downward|external>=<key>, null to leave a camera out",
                         info.info_path, "export.cameras")
    keys = DatasetKeys(images=wanted, state=state_key, action=action_key)
    sizes, video = {}, {}
    for cam, key in wanted.items():
        f = info.features[key]
        sizes[cam] = info.image_size(key)
        video[key] = {"dtype": "video", "shape": tuple(int(s) for s in f["shape"]),
                      "names": list(f.get("names") or VIDEO_NAMES)}
    return MatchedLayout(info, keys, sizes, video, _vector(info, state_key, export), _vector(info, action_key, export))


def _gripper_range(info: DatasetInfo, key: str, layout: VectorLayout, columns: dict | None,
                   native: tuple[float, float]) -> tuple[float, float]:
    """The observed range of the gripper dimension (stats.json, else the data); ``native`` when none
    or when it is degenerate (the gripper never moved)."""
    if "gripper" not in layout.quantities:
        return native
    j = layout.quantities.index("gripper")
    lo_hi = feature_range(info.root, key, j)
    if lo_hi is None and columns is not None and len(columns[key]):
        lo_hi = float(columns[key][:, j].min()), float(columns[key][:, j].max())
    if lo_hi is None or not np.isfinite(lo_hi).all() or lo_hi[1] - lo_hi[0] < 1e-6:
        return native
    return lo_hi


@functools.lru_cache(maxsize=16)
def _matched_schema(export_json: str, info_mtime: int) -> DatasetSchema:
    export = ExportConfig(**json.loads(export_json))
    m = matched_layout(export)
    info = m.info
    columns = None
    if info.total_episodes > 0:
        columns = read_columns(info.root, (m.keys.state, m.keys.action))
    inference = None
    if columns is not None and len(columns["episode_index"]):
        inference = infer_action_meaning(columns[m.keys.state], columns[m.keys.action], columns["episode_index"],
                                         m.state.quantities, m.action.quantities, export.action_ratio)
    if export.action != "auto":
        meaning = export.action
        note = "export.action" + (f"; {inference.describe()}" if inference else "; no episodes to check it against")
    elif inference is None:
        raise InputError("export.action=auto: the dataset has no episodes to infer the action meaning from; set "
                         "export.action=delta|absolute", info.info_path, "export.action")
    elif inference.meaning is None:
        raise InputError(f"export.action=auto: {inference.describe()}; set export.action=delta|absolute",
                         info.info_path, "export.action")
    else:
        meaning = inference.meaning
        note = f"inferred: {inference.describe()}"
    native_action = APERTURE_RANGE if meaning == "absolute" else COMMAND_RANGE
    state = dataclasses.replace(m.state, gripper_range=_gripper_range(info, m.keys.state, m.state, columns,
                                                                      APERTURE_RANGE))
    action = dataclasses.replace(m.action, gripper_range=_gripper_range(info, m.keys.action, m.action, columns,
                                                                        native_action))
    return DatasetSchema(keys=m.keys, image_sizes=m.image_sizes, video_features=m.video_features, state=state,
                         action=action, action_meaning=meaning, meaning_note=note, source=str(info.root),
                         inference=inference, order=tuple(info.features))


def dataset_schema(export: ExportConfig, size: ImageSize | int | str | None = None) -> DatasetSchema:
    """The schema the export writes: ``export.match``'s (cached while its info.json is unchanged), or the
    default layout at ``size`` (`ImageSize.parse` forms)."""
    if export.match:
        path = Path(export.match) / "meta" / "info.json"
        mtime = path.stat().st_mtime_ns if path.is_file() else -1
        return _matched_schema(json.dumps(dataclasses.asdict(export), sort_keys=True), mtime)
    if size is None:
        raise ValueError("the default schema needs an image size")
    return default_schema(export, ImageSize.parse(size))


def features(export: ExportConfig, resolution: ImageSize | int | str) -> dict[str, dict]:
    """LeRobot ``features`` of the dataset (`dataset_schema`)."""
    return dataset_schema(export, resolution).features()
