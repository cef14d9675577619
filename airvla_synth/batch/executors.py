"""Executors: run a task function on attempt indices in the driver, a local process pool, or Ray.

All three have the same small interface: ``submit(attempt, *args)`` queues ``fn(*args)``,
``wait_any()`` returns the ``(attempt, result)`` pairs that finished (at least one while any is
pending), ``close()`` shuts down; ``workers`` is how many run at once. The stage decides what an
attempt is; an executor only runs it.

- `InlineExecutor`: one at a time, in the driver process (no pickling; what tests and one-worker
  runs use).
- `ProcessExecutor`: a pool of local processes forked from a fresh fork server that imported the
  heavy modules once (``preload``); no inherited thread pools. A worker killed mid-task breaks the
  pool: it is restarted (``on_restart`` runs first, e.g. to remove partial output) and the tasks
  that were in flight are submitted again.
- `RayExecutor`: Ray tasks (one CPU each) on a cluster address or a Ray started here (``"local"``);
  Ray re-runs a task whose worker died. Nothing goes through a shared filesystem: an argument object
  passed to consecutive ``submit`` calls (the config, the inputs every attempt reads) is put into Ray's
  object store once and each task gets its reference; results come back through the object store too.

``receive`` (every executor): a function the driver applies to each result as it arrives; what it
returns is the result ``wait_any`` hands out (the episodes stage writes the files a Ray worker sent back
and keeps only the small outcome).

`ray_node_id`: the Ray node a task runs on, asked from inside the task (the episodes stage journals it).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from airvla_synth.errors import InputError


def ray_node_id() -> str:
    """The id (hex) of the Ray node this process runs on when it is connected to Ray (a Ray worker, or a
    driver after ``ray.init``), else "" (inline without Ray, a process-pool worker). Never imports Ray."""
    ray = sys.modules.get("ray")
    if ray is None or not ray.is_initialized():
        return ""
    return ray.get_runtime_context().get_node_id()


def _init_worker(env: dict[str, str]) -> None:
    os.environ.update(env)


def _same(result: Any) -> Any:
    return result


class InlineExecutor:
    """Runs tasks one at a time in the driver process."""

    name = "inline"

    def __init__(self, fn: Callable, receive: Callable[[Any], Any] | None = None) -> None:
        self.fn, self.receive = fn, receive or _same
        self.workers = 1
        self._ready: list[tuple[int, Any]] = []

    def submit(self, attempt: int, *args) -> None:
        self._ready.append((attempt, self.receive(self.fn(*args))))

    def wait_any(self) -> list[tuple[int, Any]]:
        ready, self._ready = self._ready, []
        return ready

    def close(self) -> None:
        self._ready = []


class ProcessExecutor:
    """A pool of ``workers`` local processes from a fork server that preloaded ``preload`` modules."""

    name = "processes"

    def __init__(self, fn: Callable, workers: int, env: dict[str, str] | None = None,
                 preload: Sequence[str] = (), on_restart: Callable[[], None] | None = None, max_restarts: int = 3,
                 receive: Callable[[Any], Any] | None = None):
        self.fn, self.workers, self.env, self.receive = fn, workers, dict(env or {}), receive or _same
        self.preload, self.on_restart = list(preload), on_restart
        self.max_restarts, self.restarts = max_restarts, 0
        self._pending: dict[Future, tuple[int, tuple]] = {}
        self._pool = self._start()

    def _start(self) -> ProcessPoolExecutor:
        os.environ.update(self.env)  # the fork server inherits these
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(self.preload)
        return ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_init_worker, initargs=(self.env,))

    def submit(self, attempt: int, *args) -> None:
        self._pending[self._pool.submit(self.fn, *args)] = (attempt, args)

    def wait_any(self) -> list[tuple[int, Any]]:
        done, _ = wait(list(self._pending), return_when=FIRST_COMPLETED)
        out, broken = [], False
        for fut in done:
            attempt, args = self._pending.pop(fut)
            try:
                result = fut.result()
            except BrokenProcessPool:
                broken = True
                self._pending[fut] = (attempt, args)
            else:
                out.append((attempt, self.receive(result)))
        if broken:
            self._restart()
        return out

    def _restart(self) -> None:
        if self.restarts >= self.max_restarts:
            raise RuntimeError(f"worker processes died {self.restarts + 1} times; giving up")
        self.restarts += 1
        self._pool.shutdown(wait=False, cancel_futures=True)
        retry = list(self._pending.values())
        self._pending.clear()
        if self.on_restart is not None:
            self.on_restart()
        self._pool = self._start()
        for attempt, args in retry:
            self.submit(attempt, *args)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class RayExecutor:
    """Ray tasks on a cluster (``address``) or a local instance (``"local"``); one CPU per task.

    ``workers`` tasks run at once (0 = every CPU of the cluster). Every node needs the package
    installed; no folder needs to be shared: an argument object given to consecutive ``submit`` calls
    is put into the object store once (kept there until ``close``)."""

    name = "ray"

    def __init__(self, fn: Callable, workers: int, address: str, env: dict[str, str] | None = None,
                 receive: Callable[[Any], Any] | None = None):
        try:
            import ray  # lazy: ray is optional (the [ray] extra) and slow to import
        except ImportError as exc:
            raise InputError(f"Ray address {address!r} given but ray is not installed "
                             "(pip install -e '.[ray]')", "command line", "--ray / batch.ray_address") from exc
        self._ray = ray
        self._owns = False
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                      "runtime_env": {"env_vars": dict(env or {})}}
            if address == "local":
                ray.init(num_cpus=workers or None, **kwargs)
            else:
                ray.init(address=address, **kwargs)
            self._owns = True
        cluster = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self.workers = min(workers, cluster) if workers else cluster
        self._remote = ray.remote(num_cpus=1, max_retries=3)(fn)
        self.receive = receive or _same
        self._pending: dict[Any, int] = {}
        self._put: dict[int, tuple[Any, Any]] = {}
        self._last: dict[int, Any] = {}

    def _shared(self, arg: Any) -> Any:
        """``arg``'s object-store reference when the same object was an argument of the previous submit
        too (put once, kept for the run), else ``arg`` (sent with its task)."""
        if isinstance(arg, (bool, int, float, str, bytes, type(None))):
            return arg
        put = self._put.get(id(arg))
        if put is not None and put[0] is arg:
            return put[1]
        if self._last.get(id(arg)) is arg:
            self._put[id(arg)] = (arg, self._ray.put(arg))
            return self._put[id(arg)][1]
        return arg

    def submit(self, attempt: int, *args) -> None:
        self._pending[self._remote.remote(*(self._shared(a) for a in args))] = attempt
        self._last = {id(a): a for a in args}

    def wait_any(self) -> list[tuple[int, Any]]:
        ready, _ = self._ray.wait(list(self._pending), num_returns=1)
        return [(self._pending.pop(ref), self.receive(self._ray.get(ref))) for ref in ready]

    def close(self) -> None:
        self._put.clear()
        self._last.clear()
        if self._owns:
            self._ray.shutdown()


def make_executor(fn: Callable, workers: int, ray_address: str | None, env: dict[str, str],
                  preload: Sequence[str] = (), on_restart: Callable[[], None] | None = None,
                  receive: Callable[[Any], Any] | None = None):
    """Ray when ``ray_address`` is set, else a process pool for ``workers`` > 1, else inline."""
    if ray_address:
        return RayExecutor(fn, workers, ray_address, env, receive=receive)
    if workers > 1:
        return ProcessExecutor(fn, workers, env, preload=preload, on_restart=on_restart, receive=receive)
    return InlineExecutor(fn, receive=receive)
