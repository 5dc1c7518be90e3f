"""Fixtures shared by the test modules."""
from __future__ import annotations

import signal

import pytest

# A suite started in the background of a non-interactive shell (`make test &`, nohup) inherits SIGINT ignored, and
# Python then installs no KeyboardInterrupt handler: the Ctrl-C tests (test_fail_fast, the plug-in and eval tests)
# failed, one leaving its bench subprocess running. Put back what an interactive run has; a handler (unlike an
# ignored signal) is reset on exec, so the tests' subprocesses get Python's default too.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(scope="module")
def golden_io():
    """The published implementation's fixed inputs and its outputs on them (tests/golden/golden_io.npz), as
    arrays: the oracle of the network, cutout, loss and post-processing tests (a fresh copy per module, as a test
    may write into them)."""
    from testpaths import golden_arrays

    return golden_arrays("golden_io.npz")


@pytest.fixture(scope="module")
def one_torch_thread():
    """Run a module's torch work on one thread: deterministic sums, and room for pytest-xdist's workers."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


# --- expensive module fixtures built once under pytest-xdist ------------------------------------------------
# `make test` runs `pytest -n 2 --dist loadgroup`. Plain `-n 2` may send a module's tests to both workers, and
# each worker then builds the module's fixtures: a training run or a simulated bench suite, tens of seconds,
# twice. The tests that use one of the fixtures below (each takes 5 s or more to build; the names are those of
# their modules' fixtures) are put in their module's group, which one worker runs; every other test still goes
# wherever a worker is free.
_EXPENSIVE_MODULE_FIXTURES = {"bench_run", "uninterrupted", "seq_run", "spaam_run", "suite", "trained"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if _EXPENSIVE_MODULE_FIXTURES.intersection(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))


# --- hypothesis profiles -----------------------------------------------------------------------------------
# "default" keeps `make test` within its budget (tests/README.md records the counts and times); "long" is for
# an occasional deeper search: HYPOTHESIS_PROFILE=long python -m pytest tests/test_properties.py. Both are
# derandomized (the same examples on every run and machine) and keep no example database between runs.
import os  # noqa: E402

from hypothesis import HealthCheck, settings  # noqa: E402

_COMMON = dict(deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("default", max_examples=25, **_COMMON)
settings.register_profile("long", max_examples=1000, **_COMMON)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
