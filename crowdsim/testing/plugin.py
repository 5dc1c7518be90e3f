"""pytest plugin: crowdsim's exact-ground-truth helpers as fixtures (registered as the ``pytest11`` entry point ``crowdsim``).

After ``pip install crowdsim`` every test suite has these fixtures::

    def test_detector(crowd_stream, score_detections):
        stream = crowd_stream("corridor", num_scans=40, seed=1)      # a ScenarioStream, simulated once per session
        dets = [my_detector(scan.ranges) for scan in stream.scans]
        score = score_detections(dets, stream.truth, radius=0.5, min_beams=3)
        assert score.ap > 0.6, score.summary()

    def test_no_ghosts(crowd_stream, crowd_assert):
        stream = crowd_stream("empty", num_scans=20)
        crowd_assert.no_false_positives([my_detector(s.ranges) for s in stream.scans], stream.truth, threshold=0.5)

Fixtures:

- ``crowd_stream``: factory ``crowd_stream(scenario="hall", scanner="drow", seed=0, num_scans=100,
  num_pedestrians=None, ideal=False) -> CachedStream``. The result iterates like
  :class:`crowdsim.testing.ScenarioStream` and also has ``.scans``, ``.truth`` (lists) and ``.stream``.
  Streams are simulated once per test session and shared by every test that asks for the same arguments.
- ``score_detections``: :func:`crowdsim.testing.score_detections`.
- ``oracle_detector``: :func:`crowdsim.testing.oracle_detector`.
- ``crowd_detector``: :func:`crowdsim.testing.load_detector`: ``crowd_detector("legs")``,
  ``crowd_detector("my_package.detector:make_detector", threshold=0.3)``, ``crowd_detector("my-entry-point")``
  or ``crowd_detector(ckpt="model.pt")``: a detector by the names ``crowdsim-bench --detector`` takes.
- ``crowd_assert``: a namespace with ``detects_all``, ``min_ap`` and ``no_false_positives``
  (:func:`crowdsim.testing.assert_detects_all`, ...).

The plugin imports crowdsim lazily (only when a fixture is used), so it costs nothing in test suites
that never ask for it.
"""
from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, Callable, Iterator

import pytest


@dataclass(frozen=True, eq=False)
class CachedStream:
    """A simulated :class:`~crowdsim.testing.ScenarioStream` kept in memory: ``scans`` and ``truth`` lists."""

    stream: Any
    scans: list
    truth: list

    def __iter__(self) -> Iterator[tuple[Any, Any]]:
        return iter(zip(self.scans, self.truth))

    def __len__(self) -> int:
        return len(self.scans)


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "crowdsim: a test that uses crowdsim's simulated ground truth")


@pytest.fixture(scope="session")
def _crowdsim_stream_cache() -> dict:
    return {}


@pytest.fixture
def crowd_stream(_crowdsim_stream_cache: dict) -> Callable[..., CachedStream]:
    """Factory: ``crowd_stream(scenario="hall", scanner="drow", seed=0, num_scans=100, num_pedestrians=None, ideal=False)``."""
    from crowdsim.testing import ScenarioStream

    def make(scenario: Any = "hall", scanner: Any = "drow", seed: int = 0, num_scans: int = 100,
             num_pedestrians: int | None = None, ideal: bool = False) -> CachedStream:
        stream = ScenarioStream(scenario, scanner, seed, num_scans, num_pedestrians, ideal)
        try:
            key = (stream.scenario, stream.scanner, stream.seed, stream.num_scans, stream.num_pedestrians, stream.ideal)
            hash(key)
        except TypeError:  # an unhashable scenario or scanner object: simulate without caching
            key = None
        if key is not None and key in _crowdsim_stream_cache:
            return _crowdsim_stream_cache[key]
        scans, truth = stream.collect()
        out = CachedStream(stream, scans, truth)
        if key is not None:
            _crowdsim_stream_cache[key] = out
        return out

    return make


@pytest.fixture
def score_detections() -> Callable[..., Any]:
    """:func:`crowdsim.testing.score_detections`."""
    from crowdsim.testing import score_detections as f

    return f


@pytest.fixture
def oracle_detector() -> Callable[..., Any]:
    """:func:`crowdsim.testing.oracle_detector` (reads the simulator's beam labels: an oracle, not a detector)."""
    from crowdsim.testing import oracle_detector as f

    return f


@pytest.fixture
def crowd_detector() -> Callable[..., Any]:
    """:func:`crowdsim.testing.load_detector`: a detector by name, entry point, ``module:factory`` or ``ckpt=``."""
    from crowdsim.testing import load_detector

    return load_detector


@pytest.fixture
def crowd_assert() -> SimpleNamespace:
    """``crowd_assert.detects_all(...)``, ``crowd_assert.min_ap(...)``, ``crowd_assert.no_false_positives(...)``."""
    from crowdsim import testing as t

    return SimpleNamespace(detects_all=t.assert_detects_all, min_ap=t.assert_min_ap,
                           no_false_positives=t.assert_no_false_positives)
