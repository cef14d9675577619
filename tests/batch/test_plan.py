"""`batch.workers: auto` (and ``--workers 0``): processes and threads from the cores, the memory and the
splat's size (`plan_workers`), the one meaning of 0 in every command, and what ``run`` prints."""

from __future__ import annotations

import argparse

import pytest

from airvla_synth.batch.config import AUTO
from airvla_synth.batch.plan import MEMORY_SHARE, available_memory, plan_workers, worker_bytes
from airvla_synth.commands.run import add_workers_argument, checked_workers
from airvla_synth.config import load_config
from airvla_synth.errors import InputError

GB = 1_000_000_000


def test_auto_is_one_process_per_core_with_the_cores_shared_out():
    plan = plan_workers(AUTO, 0, 50_000, cores=2, memory=20 * GB)
    assert (plan.processes, plan.threads) == (2, 1)
    assert "auto" in plan.describe() and "2 processes x 1 thread" in plan.describe()
    assert (plan_workers(AUTO, 0, 50_000, cores=8, memory=100 * GB).processes,
            plan_workers(AUTO, 0, 50_000, cores=8, memory=100 * GB).threads) == (8, 1)
    assert plan_workers(AUTO, 3, 50_000, cores=2, memory=20 * GB).threads == 3     # batch.worker_threads wins
    one = plan_workers(AUTO, 0, 50_000, cores=2, memory=20 * GB, tasks=1)         # one episode: no pool
    assert (one.processes, one.threads) == (1, 2) and "episode" in one.why
    assert plan_workers(AUTO, 0, 50_000, cores=2, memory=20 * GB, tasks=16).processes == 2


def test_auto_starts_fewer_processes_when_a_1m_splat_each_would_not_fit():
    one = worker_bytes(1_000_000)
    assert 1.5 * GB < one < 3 * GB                                   # a 1M splat per process: about 2 GB
    fits_two = int(2 * one / MEMORY_SHARE) + 1
    assert plan_workers(AUTO, 0, 1_000_000, cores=2, memory=fits_two).processes == 2
    tight = plan_workers(AUTO, 0, 1_000_000, cores=2, memory=fits_two - one)
    assert (tight.processes, tight.threads) == (1, 2)                # one process, both cores as threads
    assert "GB available" in tight.why and "1,000,000 Gaussians" in tight.why
    assert plan_workers(AUTO, 0, 1_000_000, cores=4, memory=1).processes == 1   # never fewer than one
    many = plan_workers(AUTO, 0, 10_000_000, cores=16, memory=64 * GB)
    assert many.processes == int(MEMORY_SHARE * 64 * GB) // worker_bytes(10_000_000) < 16


def test_a_given_count_is_kept_and_memory_is_read_from_the_machine(tmp_path):
    plan = plan_workers(3, 0, 1_000_000, cores=2, memory=1)
    assert (plan.processes, plan.threads, plan.why) == (3, 1, "batch.workers")
    info = tmp_path / "meminfo"
    info.write_text("MemTotal:       24000000 kB\nMemAvailable:   12345678 kB\n")
    assert available_memory(info) == 12345678 * 1024
    info.write_text("nothing here\n")
    assert available_memory(info) is None
    assert available_memory(tmp_path / "missing") is None


def test_auto_is_the_default_and_reads_as_zero():
    assert load_config("gate_left").batch.workers == AUTO == 0
    assert load_config("gate_left", ["batch.workers=auto"]).batch.workers == 0
    assert load_config("gate_left", ["batch.workers=2"]).batch.workers == 2


@pytest.mark.parametrize("given, want", [(None, None), ("0", 0), ("2", 2)])
def test_workers_argument_means_the_same_in_every_command(given, want):
    parser = argparse.ArgumentParser()
    add_workers_argument(parser)
    args = parser.parse_args([] if given is None else ["--workers", given])
    assert checked_workers(args) == want


def test_negative_workers_is_an_input_error():
    parser = argparse.ArgumentParser()
    add_workers_argument(parser)
    with pytest.raises(InputError, match="--workers"):
        checked_workers(parser.parse_args(["--workers", "-1"]))
