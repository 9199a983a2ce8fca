"""Shared test setup: a private dataset cache and one torch thread.

The test models are tiny: one thread runs them fastest, and more threads than free cores make
torch's thread pool spin (tens of times slower on a loaded two-core machine)."""

import os

import pytest
import torch

torch.set_num_threads(1)
os.environ.setdefault("OMP_NUM_THREADS", "1")  # subprocesses (CLI and example tests) too
# Ray clusters the tests start (and those of their subprocesses) listen on the loopback
# address only, not on the machine's network address (read when Ray is first imported).
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
# Their workers at the tests' own priority, not Ray's niceness 15: beside other work at the
# default niceness the Ray tests would get only the CPU time it leaves (README, Priority).
os.environ.setdefault("RAY_worker_niceness", "0")


@pytest.fixture(autouse=True, scope="session")
def _private_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    os.environ["SEDC_CACHE_DIR"] = str(tmp_path_factory.mktemp("sedc-cache"))


@pytest.fixture(autouse=True)
def _one_thread_again() -> None:
    """In-process CLI runs set their own thread count (``--threads``); restore one thread after
    every test so that none leaks into the next."""
    yield
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)
