"""Attempts issued in index order until the first ``episodes`` accepted ones are known.

`run_in_order` is the one loop both the trajectories and the episodes stage run over an executor:
attempts 0, 1, 2, ... are submitted (skipping those already ``done``), never more in flight than
the executor can run (x ``in_flight_per_worker``) and never more than the episodes still missing,
so nothing past the last needed attempt is flown. The chosen attempts are the first ``episodes``
accepted ones in index order: the result does not depend on the executor or the worker count.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from tqdm import tqdm

Outcome = TypeVar("Outcome")


def first_accepted(outcomes: dict[int, Any], episodes: int, upto: int,
                   accepted: Callable[[Any], bool]) -> list[int] | None:
    """The first ``episodes`` accepted attempts below ``upto`` if every attempt before the last of
    them is done, else None."""
    chosen = []
    for k in range(upto):
        o = outcomes.get(k)
        if o is None:
            return None
        if accepted(o):
            chosen.append(k)
            if len(chosen) == episodes:
                return chosen
    return None


@dataclass
class OrderedRun:
    """What `run_in_order` did: ``chosen`` attempts (None: the cap was reached first), every
    ``outcomes`` known (done before or flown now), how many attempts this call ran."""

    chosen: list[int] | None
    outcomes: dict[int, Any]
    ran: int


def run_in_order(executor, task_args: Callable[[int], tuple], episodes: int, max_attempts: int,
                 accepted: Callable[[Any], bool], done: dict[int, Any] | None = None,
                 on_result: Callable[[int, Any], None] | None = None, in_flight_per_worker: int = 2,
                 progress: bool = True, desc: str = "episodes") -> OrderedRun:
    """Run ``executor`` on attempts ``task_args(k)`` until the first ``episodes`` accepted attempts
    (``accepted(outcome)``) below ``max_attempts`` are known; ``on_result(k, outcome)`` sees each
    new outcome in the driver as it arrives. The executor is not closed here."""
    outcomes: dict[int, Any] = dict(done or {})
    in_flight: set[int] = set()
    next_attempt, ran = 0, 0

    def accepted_count(below: int = max_attempts) -> int:
        return sum(accepted(o) for k, o in outcomes.items() if k < below)

    chosen = first_accepted(outcomes, episodes, max_attempts, accepted)
    bar = tqdm(total=episodes, desc=desc, unit="ep", disable=not progress or chosen is not None)
    bar.update(min(episodes, accepted_count()))
    try:
        while chosen is None:
            capacity = executor.workers * in_flight_per_worker
            while (len(in_flight) < capacity and next_attempt < max_attempts
                   and accepted_count(next_attempt) + len(in_flight) < episodes):
                if next_attempt not in outcomes:
                    executor.submit(next_attempt, *task_args(next_attempt))
                    in_flight.add(next_attempt)
                next_attempt += 1
            if not in_flight:
                if next_attempt >= max_attempts:
                    break
                chosen = first_accepted(outcomes, episodes, max_attempts, accepted)
                continue
            for attempt, outcome in executor.wait_any():
                in_flight.discard(attempt)
                outcomes[attempt] = outcome
                ran += 1
                if on_result is not None:
                    on_result(attempt, outcome)
                if accepted(outcome) and accepted_count() <= episodes:
                    bar.update(1)
                bar.set_postfix(attempts=len(outcomes), refresh=False)
            chosen = first_accepted(outcomes, episodes, max_attempts, accepted)
    finally:
        bar.close()
    return OrderedRun(chosen, outcomes, ran)
