"""The numbers of an evaluation: rates with their Wilson 95 % intervals, a mean with its t interval.

`wilson_interval(k, n)` is the score interval of a binomial proportion (Wilson 1927): it stays inside
[0, 1] and is not degenerate at 0 / n or n / n, where the normal interval is. `mean_interval(values)` is
the Student-t interval of a mean. `paired_comparison(a, b)` is the exact McNemar test of two policies flown
from the same starts. `summarize(records)` gives the top-level numbers of ``eval.json`` from
its per-episode records (`rollout.EpisodeResult.record`).
"""

from __future__ import annotations

import collections
import math

import numpy as np
from scipy import stats

from airvla_synth.sim.outcome import OUTCOMES

CONFIDENCE = 0.95


def wilson_interval(successes: int, trials: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """(low, high) of the Wilson score interval for ``successes`` of ``trials``; (0, 1) for no trials."""
    if trials <= 0:
        return 0.0, 1.0
    z = float(stats.norm.ppf(0.5 + 0.5 * confidence))
    p = successes / trials
    denom = 1.0 + z * z / trials
    center = (p + z * z / (2 * trials)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials))
    return max(0.0, center - half), min(1.0, center + half)


def mean_interval(values, confidence: float = CONFIDENCE) -> tuple[float, float, float]:
    """(mean, low, high): the mean of ``values`` and its Student-t interval (nan bounds for fewer than 2)."""
    v = np.asarray(list(values), dtype=float)
    if v.size == 0:
        return math.nan, math.nan, math.nan
    mean = float(v.mean())
    if v.size < 2:
        return mean, math.nan, math.nan
    half = float(stats.t.ppf(0.5 + 0.5 * confidence, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return mean, mean - half, mean + half


def mcnemar_exact_p(only_a: int, only_b: int) -> float:
    """Two-sided p-value of the exact McNemar test: of the ``only_a + only_b`` discordant pairs (starts where one
    policy succeeded and the other did not), the chance under "both equally good" (each discordant pair
    Binomial(1/2)) of a split at least as uneven as the one seen; 1.0 without discordant pairs."""
    n = only_a + only_b
    if n == 0:
        return 1.0
    return float(stats.binomtest(min(only_a, only_b), n, 0.5, alternative="two-sided").pvalue)


def paired_comparison(a: dict, b: dict) -> dict:
    """Policy A against policy B on the starts both flew: ``a`` and ``b`` map a start key (e.g. (scene, attempt))
    to success (bool). Returns ``n`` (shared starts), ``both``, ``only_a``, ``only_b``, ``neither`` and
    ``mcnemar_p`` (`mcnemar_exact_p`); ValueError when they share no start."""
    shared = sorted(set(a) & set(b))
    if not shared:
        raise ValueError("the two evaluations share no start: a paired comparison needs the same starts")
    both = sum(bool(a[k]) and bool(b[k]) for k in shared)
    only_a = sum(bool(a[k]) and not bool(b[k]) for k in shared)
    only_b = sum(bool(b[k]) and not bool(a[k]) for k in shared)
    return {"n": len(shared), "both": both, "only_a": only_a, "only_b": only_b,
            "neither": len(shared) - both - only_a - only_b, "mcnemar_p": mcnemar_exact_p(only_a, only_b)}


def finite_or_none(value: float) -> float | None:
    """``value``, or None (JSON null) when it is not finite."""
    return float(value) if math.isfinite(value) else None


def rate(records: list[dict], field: str) -> dict:
    """{"rate", "ci95", "count", "n"} of the boolean ``field`` over ``records``."""
    k = sum(bool(r[field]) for r in records)
    n = len(records)
    return {"rate": k / n if n else None, "ci95": list(wilson_interval(k, n)), "count": k, "n": n}


def summarize(records: list[dict]) -> dict:
    """Top-level numbers of an evaluation from its per-episode ``records``: ``success_rate`` and
    ``success_rate_ci95`` (Wilson), the same for ``gate_passed``, ``collision`` and ``reached_goal``, the mean
    minimum frame clearance (m, t interval), mean path length and time of the successes, the end reasons,
    ``hover_given_gate_rate`` (of the episodes that passed the gate, the share that then held the goal: the paper's
    second marker, Wilson interval), ``outcomes`` (episodes per `sim.outcome.OUTCOMES` entry, summing to the
    episodes) and ``command_clip_rate`` (frames whose command the limits changed, over all frames flown)."""
    out: dict = {}
    for field, name in (("success", "success_rate"), ("gate_passed", "gate_passed_rate"),
                        ("collision", "collision_rate"), ("reached_goal", "reached_goal_rate")):
        r = rate(records, field)
        out[name] = r["rate"]
        out[f"{name}_ci95"] = r["ci95"]
        out[f"{field}_count"] = r["count"]
    mean, lo, hi = mean_interval(r["min_frame_clearance"] for r in records)
    out["mean_min_frame_clearance_m"] = finite_or_none(mean)
    out["mean_min_frame_clearance_ci95"] = [finite_or_none(lo), finite_or_none(hi)]
    successes = [r for r in records if r["success"]]
    out["mean_success_time_s"] = finite_or_none(mean_interval(r["time"] for r in successes)[0])
    out["mean_success_path_length_m"] = finite_or_none(mean_interval(r["path_length"] for r in successes)[0])
    out["reasons"] = dict(collections.Counter(r["reason"] for r in records).most_common())
    passed = [r for r in records if r["gate_passed"]]
    given = rate(passed, "hover_after_gate")
    out["hover_given_gate_rate"] = given["rate"]
    out["hover_given_gate_rate_ci95"] = given["ci95"]
    counts = collections.Counter(r["outcome"] for r in records)
    out["outcomes"] = {name: counts.get(name, 0) for name in OUTCOMES}
    frames = sum(int(r.get("steps", 0)) for r in records)
    clips = sum(int(r.get("command_clips", 0)) for r in records)
    out["command_clip_rate"] = clips / frames if frames else None
    return out
