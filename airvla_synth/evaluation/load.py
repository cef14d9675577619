"""Which policy ``evaluate.policy`` names, and the policy itself.

``oracle`` and ``hover`` are the scripted bounds (`policies`), ``oracle_chunks`` the oracle in action chunks
(`oracle_chunks`: the upper bound of the execution modes); anything else a local LeRobot checkpoint folder
(`lerobot_policy.checkpoint_folder`). ``ws://host:port`` (an openpi policy server) is recognised and refused:
no openpi websocket peer can be installed next to LeRobot here (openpi-client and openpi-server pin numpy < 2).
"""

from __future__ import annotations

import re
from pathlib import Path

from airvla_synth.dynamics.config import MPCConfig
from airvla_synth.errors import InputError
from airvla_synth.evaluation.config import EvaluateConfig
from airvla_synth.evaluation.lerobot_policy import LeRobotPolicy, checkpoint_folder
from airvla_synth.evaluation.oracle_chunks import OracleChunks
from airvla_synth.evaluation.policies import HoverPolicy, OraclePolicy, Policy
from airvla_synth.export.schema import DatasetSchema
from airvla_synth.sim.config import SimConfig

SCRIPTED = ("oracle", "hover", "replay", "oracle_chunks")
SERVER_PREFIX = "ws://"
FIELD = "evaluate.policy"


def policy_kind(policy: str) -> str:
    """"oracle", "hover", "replay", "oracle_chunks", "server" (``ws://...``) or "checkpoint"."""
    if policy in SCRIPTED:
        return policy
    if policy.startswith(SERVER_PREFIX):
        return "server"
    return "checkpoint"


def resolve_checkpoint(policy: str) -> Path:
    """The ``pretrained_model`` folder of checkpoint ``policy``; InputError naming ``evaluate.policy`` if none."""
    folder = checkpoint_folder(policy)
    if folder is None:
        raise InputError(f"not a LeRobot checkpoint: no config.json in {policy!r}, its pretrained_model/ or its "
                         "checkpoints/last/pretrained_model/ (policies: oracle | hover | <LeRobot checkpoint folder>)",
                         policy, FIELD)
    return folder


def default_name(policy: str) -> str:
    """The output folder name of ``policy`` when ``evaluate.name`` is null: oracle, hover, ``<train dir>_<step>``
    for ``<train dir>/checkpoints/<step>/pretrained_model``, else the checkpoint folder's name."""
    kind = policy_kind(policy)
    if kind in SCRIPTED:
        return kind
    folder = resolve_checkpoint(policy).resolve()
    parts = folder.parts
    if len(parts) >= 4 and parts[-1] == "pretrained_model" and parts[-3] == "checkpoints":
        name = f"{parts[-4]}_{parts[-2]}"
    else:
        name = folder.name
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def load_policy(evaluate: EvaluateConfig, layout: DatasetSchema, fps: int, mpc: MPCConfig, sim: SimConfig) -> Policy:
    """The policy ``evaluate.policy`` names, for an env speaking the dataset schema ``layout`` at ``fps`` (Hz)
    with the ``mpc`` and ``sim`` sections (the oracle's sampling and setpoint ramp)."""
    policy = evaluate.policy
    kind = policy_kind(policy)
    if kind == "oracle":
        return OraclePolicy(fps, mpc, sim, evaluate.oracle_horizon_s)
    if kind == "hover":
        return HoverPolicy()
    if kind == "replay":
        raise ValueError("the replay policy reads a finished run's folders: the evaluate stage makes it")
    if kind == "oracle_chunks":
        return OracleChunks(fps, mpc, sim, evaluate.oracle_horizon_s)
    if kind == "server":
        raise InputError("openpi policy servers (ws://host:port) are not supported: the openpi websocket client and "
                         "server packages pin numpy < 2, which LeRobot's environment cannot hold", None, FIELD)
    return LeRobotPolicy(resolve_checkpoint(policy), layout, device=evaluate.device, field=FIELD,
                         guidance=evaluate.guidance.overrides())
