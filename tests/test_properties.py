"""Property-based tests (hypothesis) of every parser and entry point, with one property for all of them:
a clear error of our own type (a ``ValueError`` subclass of this project, one line) or a valid result;
never another exception (a traceback), never a partial output file.

Covered: DROW lines and files (random content; truncated at a hypothesis-chosen byte, and at every byte of
one small recording), ``write_recording`` on bad input, scenario and scanner files, checkpoints (truncated,
damaged, random bytes, NaN tensors, wrong keys), the argument parsing and validation of every console
script (without starting its work), and ``Detector`` inputs. Example counts: the ``default`` and ``long``
profiles of ``tests/conftest.py`` (tests/README.md).
"""
from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, assume, event, example, given, settings
from hypothesis import strategies as st

from crowdsim.errors import ScannerError, ScenarioError
from crowdsim.generate import GenerateError
from detector.cli import UsageError
from detector.runtime.checkpoint import CheckpointError, load_checkpoint
from detector.runtime.detector import Detector, ScanError
from detector.data.drow import DrowFormatError, read_recording, write_recording
from detector.data.manifest import DatasetError
from detector.runtime.protocol import DetectorError
from testpaths import GOLDEN

DROW3 = GOLDEN / "golden_drow3_state.pt"
OURS = (DrowFormatError, CheckpointError, DatasetError, UsageError, ScenarioError, ScannerError, ScanError,
        GenerateError, DetectorError)
FUNC_SCOPED = [HealthCheck.function_scoped_fixture]

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def outcome(fn, *args, ours=OURS, **kwargs):
    """``(True, result)`` or ``(False, error)`` for an error of ``ours`` with a one-line message; anything
    else propagates and fails the test."""
    try:
        return True, fn(*args, **kwargs)
    except ours as e:
        msg = str(e)
        assert msg.strip() and "\n" not in msg and "Traceback" not in msg, repr(msg)
        return False, e


def tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


# --- DROW lines and files ----------------------------------------------------------------------------------
TOKENS = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers(-5, 10 ** 6).map(str),
                   st.sampled_from(["", " ", "nan", "-0", "1e400", "0x10", "abc", "\t", "+", ".", "1_0", "١"]),
                   st.text(max_size=3))
LINES = st.lists(TOKENS, max_size=7).map(",".join)
FILES = st.builds(lambda ls, end: "\n".join(ls) + end, st.lists(LINES, max_size=6), st.sampled_from(["", "\n", "\r\n"]))


def _check_valid(rec) -> None:
    assert rec.scans.dtype == np.float32 and np.isfinite(rec.scans).all() and (rec.scans >= 0).all()
    assert np.all(np.diff(rec.seqs) > 0) and np.isin(rec.annotated_seqs, rec.seqs).all()


@given(FILES, st.booleans())
@settings(suppress_health_check=FUNC_SCOPED)
def test_random_csv_content(tmp_path, text, as_bytes):
    d = tmp_path / "r"
    d.mkdir(exist_ok=True)
    (d / "x.bag.csv").write_bytes(text.encode("utf-8", "surrogatepass") if as_bytes else
                                  text.encode("ascii", "replace"))
    ok, rec = outcome(read_recording, d / "x.bag")
    if ok:
        _check_valid(rec)


JSONISH = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-3, 40), st.floats(), st.text(max_size=3)),
                       lambda inner: st.lists(inner, max_size=3), max_leaves=8)
ANN_LINES = st.builds(lambda seq, obj, junk: f"{seq},{json.dumps(obj) if junk is None else junk}",
                      st.sampled_from(["10", "11", "12", "13", "x", "", "-1", "12.0"]), JSONISH,
                      st.one_of(st.none(), st.text(max_size=6)))


@given(st.lists(ANN_LINES, max_size=4), st.sampled_from(["wp", "wa", "wc"]))
@settings(suppress_health_check=FUNC_SCOPED)
def test_random_annotation_lines(tmp_path, lines, suffix):
    d = tmp_path / "a"
    write_recording(d, "x", [10, 11, 12, 13], [0.0, 0.1, 0.2, 0.3], np.ones((4, 3)), {"persons": [[[1.0, 0.5]]]},
                    [12])
    Path(f"{d}/x.bag.{suffix}").write_text("".join(ln + "\n" for ln in lines))
    ok, rec = outcome(read_recording, d / "x.bag")
    if ok:
        _check_valid(rec)


@pytest.fixture(scope="module")
def small_recording(tmp_path_factory):
    d = tmp_path_factory.mktemp("small")
    scans = np.array([[1.25, 2.5, 29.96], [1.3, 2.45, 29.96], [0.0, 7.125, 3.0], [4.5, 4.5, 4.5]], np.float32)
    odo = np.array([[10, 0.0, 1.0, 2.0, 0.1], [11, 0.08, 1.1, 2.0, 0.1], [12, 0.16, 1.2, 2.0, 0.2],
                    [13, 0.24, 1.3, 2.0, 0.2]])
    write_recording(d, "rec", [10, 11, 12, 13], [0.0, 0.08, 0.16, 0.24], scans,
                    {"persons": [[[1.0, 0.5]], [], [[2.0, -0.25], [3.5, 0.75]]], "walkers": [[], [[4.0, 1.0]], []]},
                    [10, 11, 13], odometry=odo)
    return d, read_recording(d / "rec.bag")


def _truncated_outcome(src: Path, dst: Path, suffix: str, cut: int):
    """Copy a recording with one file cut to ``cut`` bytes; the read is an error or an intact prefix."""
    dst.mkdir(parents=True, exist_ok=True)
    for p in src.iterdir():
        data = p.read_bytes()
        (dst / p.name).write_bytes(data[:cut] if p.name == f"rec.bag.{suffix}" else data)
    return outcome(read_recording, dst / "rec.bag")


def _is_prefix_of(rec, full) -> bool:
    """A valid read of a cut file: every scan and annotation it has is the original's, in order."""
    n, a = rec.num_scans, rec.num_annotated
    same = (np.array_equal(rec.seqs, full.seqs[:n]) and np.array_equal(rec.scans, full.scans[:n])
            and np.array_equal(rec.times, full.times[:n])
            and np.array_equal(rec.annotated_seqs, full.annotated_seqs[:a])
            and all(np.array_equal(getattr(rec, k)[i], getattr(full, k)[i])
                    for k in ("persons", "walkers", "wheelchairs") for i in range(a)))
    odo_ok = (rec.odometry is None) == (full.odometry is None) and (
        rec.odometry is None or np.array_equal(rec.odometry, full.odometry[:len(rec.odometry)]))
    return same and odo_ok


@given(st.sampled_from(["csv", "wp", "wa", "wc", "odom2"]), st.floats(0, 1))
@settings(suppress_health_check=FUNC_SCOPED)
def test_truncated_file_at_a_chosen_byte(small_recording, tmp_path, suffix, frac):
    src, full = small_recording
    size = (src / f"rec.bag.{suffix}").stat().st_size
    cut = min(int(frac * size), size - 1)
    ok, rec = _truncated_outcome(src, tmp_path / f"t{cut}{suffix}", suffix, cut)
    assert not ok or _is_prefix_of(rec, full)


def test_truncated_at_every_byte_of_a_small_recording(small_recording, tmp_path):
    """Every cut of every file: a DrowFormatError, or (cut at a line end) exactly the lines before the cut."""
    src, full = small_recording
    kinds = {"error": 0, "prefix": 0}
    for suffix in ("csv", "wp", "wa", "wc", "odom2"):
        size = (src / f"rec.bag.{suffix}").stat().st_size
        for cut in range(size):
            ok, rec = _truncated_outcome(src, tmp_path / "cut", suffix, cut)
            assert not ok or _is_prefix_of(rec, full), (suffix, cut)
            kinds["prefix" if ok else "error"] += 1
    assert kinds["error"] > 0 and kinds["prefix"] > 0
    # a cut csv is only ever read when it ends at a line end; a cut inside the last number is refused
    with open(src / "rec.bag.csv", "rb") as f:
        data = f.read()
    ok, e = _truncated_outcome(src, tmp_path / "mid", "csv", data.index(b"29.96") + 4)
    assert not ok and "the last line has no line end" in str(e)


@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=1, max_size=8),
       st.lists(st.integers(-2, 9), min_size=1, max_size=4), st.booleans())
@settings(suppress_health_check=FUNC_SCOPED)
def test_write_recording_bad_input_writes_nothing(tmp_path, ranges, seqs, annotate):
    d = tmp_path / f"w{abs(hash((tuple(ranges), tuple(seqs), annotate)))}"
    n = len(seqs)
    scans = np.resize(np.asarray(ranges, np.float32), (n, 2))
    ann = {"persons": [np.array([[ranges[0], 0.0]])]} if annotate else None
    ok, _ = outcome(write_recording, d, "x", seqs, np.arange(n) * 0.08, scans, ann, seqs[:1] if annotate else [],
                    ours=(ValueError,))
    if ok:
        back = read_recording(d / "x.bag")
        np.testing.assert_array_equal(back.scans, scans)
    else:
        assert not d.exists() or tree(d) == set()                    # no file, no temporary


# --- scenario and scanner files ----------------------------------------------------------------------------
BASE_SCENARIO = {"name": "room", "map": {"boundary": [[-3, -3], [5, -3], [5, 4], [-3, 4]], "circles": [[0, 0, 0.5]]},
                 "regions": [{"name": "all", "box": [-2, -2, 4, 3]}],
                 "robot": {"start": [3.5, 2.5, 0.0], "controller": "waypoints", "waypoints": [[-2, -2], [3, 2]]},
                 "pedestrians": [{"start": [1.0, 0.5], "regions": ["all"]}, {"start": [-1.5, 2.0], "standing": True}]}
VALUES = st.one_of(st.none(), st.booleans(), st.integers(-10, 10), st.floats(allow_nan=True, allow_infinity=True),
                   st.text(max_size=5), st.lists(st.floats(-6, 6), max_size=4),
                   st.lists(st.lists(st.floats(-6, 6), min_size=2, max_size=3), max_size=4),
                   st.dictionaries(st.text(max_size=4), st.integers(), max_size=2))
PATHS = st.sampled_from([("name",), ("description",), ("map",), ("map", "boundary"), ("map", "circles"),
                         ("map", "segments"), ("map", "polygons"), ("map", "bounds"), ("map", "nope"), ("regions",),
                         ("robot",), ("robot", "start"), ("robot", "controller"), ("robot", "radius"),
                         ("robot", "waypoints"), ("robot", "goal"), ("robot", "loop"), ("pedestrians",),
                         ("pedestrians", 0, "start"), ("pedestrians", 0, "speed"), ("pedestrians", 0, "class"),
                         ("pedestrians", 1, "radius"), ("pedestrians", 0, "regions"), ("pedestrians", 0, "group"),
                         ("social",), ("extra",), ("regions", 0, "box")])


def _mutated(base: dict, edits) -> dict:
    """``base`` with each ``(path, value)`` edit applied where its path still leads somewhere."""
    data = json.loads(json.dumps(base))
    for path, value in edits:
        node = data
        for k in path[:-1]:
            ok = (isinstance(node, dict) and k in node) or (isinstance(node, list) and isinstance(k, int)
                                                            and k < len(node))
            node = node[k] if ok else None
            if node is None:
                break
        last = path[-1]
        if isinstance(node, dict) or (isinstance(node, list) and isinstance(last, int) and last < len(node)):
            if value == "<delete>":
                if isinstance(node, dict):
                    node.pop(last, None)
            else:
                node[last] = value
    return data


@given(st.lists(st.tuples(PATHS, st.one_of(VALUES, st.just("<delete>"))), min_size=1, max_size=3))
def test_scenario_dicts(edits):
    from crowdsim.sim.scenario import scenario_from_dict

    ok, s = outcome(scenario_from_dict, _mutated(BASE_SCENARIO, edits), "gen.json")
    if not ok:
        assert str(s).startswith("gen.json: ")                      # names the file


@given(st.one_of(st.text(max_size=80), st.binary(max_size=60).map(lambda b: b.decode("latin-1"))),
       st.sampled_from([".toml", ".json"]))
@settings(suppress_health_check=FUNC_SCOPED)
def test_scenario_and_scanner_files_of_random_text(tmp_path, text, suffix):
    from crowdsim.sensor.scanner import ScannerSpec
    from crowdsim.sim.scenario import load_scenario

    from crowdsim.sim.scenario import Scenario

    p = tmp_path / f"f{suffix}"
    p.write_text(text, encoding="utf-8", errors="surrogatepass")
    ok, s = outcome(load_scenario, p)
    assert isinstance(s, Scenario) if ok else str(s).startswith(str(p))
    ok, spec = outcome(ScannerSpec.from_file, p)
    assert isinstance(spec, ScannerSpec) if ok else str(spec).startswith(str(p))


SCANNER_FIELDS = ["name", "num_beams", "angle_increment", "mirror_period", "rotations_per_scan", "max_range",
                  "min_range", "no_return", "range_resolution", "noise_sigma", "range_bias", "beam_divergence",
                  "mixed_pixels", "mixed_pixel_threshold", "mixed_pixel_subrays", "dropout_prob", "mounting_height",
                  "time_skew", "base", "bogus"]


@given(st.dictionaries(st.sampled_from(SCANNER_FIELDS),
                       st.one_of(VALUES, st.integers(0, 2000), st.floats(0, 0.1), st.sampled_from(["drow", "x"])),
                       max_size=5))
def test_scanner_dicts(data):
    from crowdsim.sensor.scanner import ScannerSpec

    ok, spec = outcome(ScannerSpec.from_dict, data, "my_lidar.toml")
    if ok:
        assert spec.num_beams >= 2 and spec.scan_period > 0
    else:
        assert str(spec).startswith("my_lidar.toml: ")


# --- checkpoints -------------------------------------------------------------------------------------------
class _Bytes(bytes):
    """The golden file's bytes with a one-line repr: hypothesis prints a failing example's fixtures too."""

    def __repr__(self) -> str:
        return f"<the {len(self)} bytes of {DROW3.name}>"


@pytest.fixture(scope="module")
def golden_bytes():
    return _Bytes(DROW3.read_bytes())


@functools.cache
def _golden_weights() -> dict:
    return torch.load(DROW3, weights_only=True)["model_state"]


@given(st.booleans(), st.floats(0, 1), st.lists(st.tuples(st.floats(0, 1), st.integers(1, 255)), max_size=3))
@settings(suppress_health_check=FUNC_SCOPED, max_examples=max(5, settings().max_examples // 2))
def test_truncated_or_damaged_checkpoints(golden_bytes, tmp_path, whole, frac, flips):
    # half the examples keep the whole file (its bytes flipped, or not), half cut it at a drawn byte
    data = bytearray(golden_bytes if whole or frac == 1 else golden_bytes[:int(frac * (len(golden_bytes) - 1))])
    for where, xor in flips:
        if data:
            data[int(where * (len(data) - 1))] ^= xor
    event(("whole file" if len(data) == len(golden_bytes) else "truncated")
          + (", bytes flipped" if bytes(data) != golden_bytes[:len(data)] else ""))
    p = tmp_path / "c.pt"
    p.write_bytes(bytes(data))
    ok, ck = outcome(load_checkpoint, p)
    if len(data) < len(golden_bytes):
        assert not ok                                          # a truncated file never loads
    if bytes(data) == golden_bytes:
        assert ok                                              # an intact file always does
    if ok:          # damage the loader let through (a flip outside the tensors' data) left every weight intact
        state, golden = ck["model_state"], _golden_weights()
        assert state.keys() == golden.keys()
        assert all(torch.equal(state[k], v) for k, v in golden.items()), "damaged weights loaded"
        assert outcome(Detector, p, model="DROW3")[0]


@given(st.binary(max_size=300))
@settings(suppress_health_check=FUNC_SCOPED)
def test_random_bytes_are_not_checkpoints(tmp_path, data):
    p = tmp_path / "r.pt"
    p.write_bytes(data)
    ok, e = outcome(load_checkpoint, p)
    assert not ok and "weights_only=False" not in str(e)


@pytest.fixture(scope="module")
def golden_state():
    return torch.load(DROW3, weights_only=True)["model_state"]


@given(st.data())
@settings(suppress_health_check=FUNC_SCOPED, max_examples=max(5, settings().max_examples // 2))
def test_nan_tensors_and_wrong_keys(golden_state, tmp_path, data):
    state = dict(golden_state)
    keys = sorted(state)
    kind = data.draw(st.sampled_from(["nan", "drop", "extra", "rename", "not_tensor", "shape"]))
    key = data.draw(st.sampled_from(keys))
    if kind == "nan":
        assume(state[key].is_floating_point() and state[key].numel())
        t = state[key].clone()
        t.view(-1)[data.draw(st.integers(0, t.numel() - 1))] = data.draw(st.sampled_from([np.nan, np.inf, -np.inf]))
        state[key] = t
    elif kind == "drop":
        del state[key]
    elif kind == "extra":
        state[key + ".extra"] = torch.zeros(1)
    elif kind == "rename":
        state["x" + key] = state.pop(key)
    elif kind == "not_tensor":
        state[key] = data.draw(st.one_of(st.integers(), st.text(max_size=3), st.none()))
    else:
        assume(state[key].numel() > 1)
        state[key] = state[key].reshape(-1)[:-1].clone()
    p = tmp_path / "k.pt"
    torch.save({"model_state": state}, p)
    ok, e = outcome(Detector, p, model="DROW3")
    assert not ok and str(e).startswith(f"checkpoint {p}"), (kind, key)


# --- every console script's argument parsing and validation, without its work -----------------------------
@pytest.fixture(scope="module")
def cli_world(tmp_path_factory):
    from dettrain_data import write_dataset

    root = tmp_path_factory.mktemp("cli")
    data = write_dataset(root / "data", {"train": 1, "val": 1, "test": 1}, seed=2, num_scans=6)
    (root / "file.txt").write_text("x")
    (root / "dir").mkdir()
    return root, data


def _path_values(root: Path, data: Path) -> list[str]:
    return [str(p) for p in (root / "file.txt", root / "dir", root / "file.txt" / "x.rrd", root / "new" / "out.rrd",
                             root / "new" / "x.pt", root / "missing.pt", root / "new.png", DROW3, data,
                             root / "dir" / "o")]


def _argv_strategy(parser, root: Path, data: Path, positional: list[str]):
    import argparse

    options = [a for a in parser._actions if a.option_strings and not isinstance(a, argparse._HelpAction)]
    value = st.one_of(st.integers(-3, 12).map(str), st.sampled_from(["0", "1", "-1", "nan", "inf", "", "x", "1,2",
                                                                     "1,,3", ",", "a=b", "1e-3", "0.5", "cpu",
                                                                     "foo", "DROW3", "DR-SPAAM", "drow", "lobby",
                                                                     "hall", "bfloat16", "fp32", "a=" + str(DROW3)]),
                      st.sampled_from(_path_values(root, data)))

    def one(action):
        if action.nargs == 0:
            return st.just([action.option_strings[0]])
        if action.choices:
            return st.one_of(st.sampled_from(list(action.choices)), value).map(lambda v: [action.option_strings[0], v])
        return value.map(lambda v: [action.option_strings[-1], v])

    pairs = st.lists(st.sampled_from(options).flatmap(one), max_size=4)
    pos = st.sampled_from(positional) if positional else st.just(None)
    return st.tuples(pos, pairs).map(lambda t: ([t[0]] if t[0] is not None else []) + [x for p in t[1] for x in p])


def _script(name: str):
    from benchmarks.bench import cli as bench
    from crowdsim import cli, generate
    from detector.eval import cli as eval_cli
    from detector.train import trainer as train

    return {"crowdsim-sim": (cli._parser(), cli.parse_args, False),
            "crowdsim-generate": (generate._parser(), generate.parse_args, True),
            "crowdsim-train": (train.build_parser(), lambda a: train.check_paths(train.parse_args(a)), True),
            "crowdsim-eval": (eval_cli.build_parser(), eval_cli.parse_args, True),
            "crowdsim-bench": (bench._parser(), bench.parse_args, False)}[name]


@pytest.mark.parametrize("name", ["crowdsim-sim", "crowdsim-generate", "crowdsim-train", "crowdsim-eval",
                                  "crowdsim-bench"])
@given(data=st.data())
@settings(suppress_health_check=FUNC_SCOPED)
def test_console_script_validation(cli_world, name, data):
    root, dataset = cli_world
    parser, validate, needs_positional = _script(name)
    positional = ([str(dataset), str(root / "file.txt"), str(root / "dir"), str(root / "nowhere")]
                  if needs_positional else [])
    argv = data.draw(_argv_strategy(parser, root, dataset, positional))
    if name == "crowdsim-eval" and "--ckpt" not in argv:
        argv += ["--ckpt", data.draw(st.sampled_from([str(DROW3), str(root / "file.txt")]))]
    if name == "crowdsim-eval" and "--out" not in argv:
        argv += ["--out", data.draw(st.sampled_from(_path_values(root, dataset)))]
    before = tree(root)
    outcome(validate, argv)
    assert tree(root) == before, argv                      # validation never writes anything


# --- Detector inputs ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def detector():
    return Detector(DROW3, model="DROW3")


SPECIAL = st.sampled_from([np.nan, np.inf, -np.inf, -1e-9, -5.0, 0.0, 29.99, 1e6])


# the scanner's length most of the time (3 draws in 4), so that the valid-input branch runs in every profile
LENGTHS = st.one_of(st.just(450), st.just(450), st.just(450), st.integers(0, 460))


@given(LENGTHS, st.sampled_from(["float32", "float64", "int32", "int64", "bool", "U1"]),
       st.lists(st.tuples(st.integers(0, 459), SPECIAL), max_size=4), st.booleans())
@example(450, "float32", [], True).via("the valid branch, whatever the profile draws")
@example(450, "int64", [(3, 1e6)], True).via("an integer scan, clipped")
@settings(suppress_health_check=FUNC_SCOPED)
def test_detector_inputs(detector, n, dtype, specials, run):
    scan = np.full(n, 3.0)
    for i, v in specials:
        if i < n:
            scan[i] = v
    if dtype == "U1":
        arr = np.array(["a"] * n)
    elif dtype.startswith("int") or dtype == "bool":
        arr = np.nan_to_num(scan, nan=1, posinf=1, neginf=-1).astype(dtype)
    else:
        arr = scan.astype(dtype)
    # the contract, written out: 450 numbers (not bools), each finite and >= 0
    valid = (n == 450 and dtype not in ("bool", "U1") and bool(np.isfinite(arr.astype(np.float64)).all())
             and bool((arr >= 0).all()))
    event(("valid" + (" and run" if run else "")) if valid else "refused")
    ok, checked = outcome(detector.check_scan, arr)
    assert ok == valid, (n, dtype, specials, checked)
    if ok:
        assert checked.shape == (450,) and checked.dtype == np.float32
        assert np.array_equal(checked, np.minimum(arr.astype(np.float64), 29.99).astype(np.float32))
        if run:
            xy, cls, mask = detector(arr)
            assert xy.shape == (len(cls), 2) and np.isfinite(xy).all() and mask.shape == (450,)
    else:
        assert str(checked).startswith("Detector: scan")


# --- issue 26: a plug-in's BaseException, a manifest that cannot vouch for its folder, ONNX metadata --------------
class _PluginBase(BaseException):
    """A plug-in's own BaseException subclass."""


RAISED = st.one_of(st.builds(SystemExit, st.one_of(st.none(), st.integers(-3, 300), st.text(max_size=5))),
                   st.sampled_from([GeneratorExit(), KeyboardInterrupt(), _PluginBase("x"), RuntimeError("bug"),
                                    MemoryError(), StopIteration(), RecursionError()]))


@given(RAISED, st.sampled_from(["reset", "__call__", "observe", "detect_streams"]), st.integers(0, 3))
def test_whatever_a_plugin_raises_is_a_detector_error_naming_it(exc, where, ok_scans):
    """Any exception out of a plug-in, BaseException included (but the user's Ctrl-C, with a SIGINT delivered:
    tests/detector/runtime/test_protocol.py), is a one-line DetectorError naming the detector and the call."""
    from detector.runtime.protocol import CheckedDetector

    class Plugin:
        armed = False

        def reset(self):
            if self.armed and where == "reset":
                raise exc

        def observe(self, ranges):
            if self.armed and where == "observe":
                raise exc

        def __call__(self, ranges):
            if self.armed and where == "__call__":
                raise exc
            return np.zeros((0, 2)), np.zeros(0)

        def detect_streams(self, ranges, slots, new, scored):
            if self.armed:
                raise exc
            return [(np.zeros((0, 2)), np.zeros(0))] * len(slots)

    det = CheckedDetector(Plugin(), "p", 450)
    scan = np.full(450, 4.0)
    for _ in range(ok_scans):
        det(scan)
    det.det.armed = True
    call = {"reset": det.reset, "__call__": lambda: det(scan), "observe": lambda: det.observe(scan),
            "detect_streams": lambda: det.detect_streams(scan[None], np.zeros(1, np.int64), np.ones(1, bool),
                                                         np.ones(1, bool))}[where]
    ok, e = outcome(call)
    assert not ok and isinstance(e, DetectorError) and e.__cause__ is exc
    assert str(e).startswith("detector 'p'") and f"{where}()" in str(e) and type(exc).__name__ in str(e)
    if where in ("__call__", "observe"):
        assert f"at scan {ok_scans} of its stream" in str(e)


@pytest.fixture(scope="module")
def generated_set(tmp_path_factory):
    """A tiny crowdsim-generate data set (3 recordings: train 2, test 1)."""
    from crowdsim import generate as gen

    root = tmp_path_factory.mktemp("gen") / "ds"
    assert gen.main([str(root), "--recordings", "3", "--scans", "8", "--scenarios", "corridor", "--annotate", "all",
                     "--seed", "2", "--split", "0.67,0,0.33", "--no-progress"]) == 0
    return root


# a change to the manifest that leaves it unable to vouch for the folder: (what, how to make it)
_MANIFEST_EDITS = {
    "drop an entry": lambda m, i: m["recordings"].pop(i % len(m["recordings"])),
    "rename an entry": lambda m, i: m["recordings"][i % len(m["recordings"])].update(name="sim_99999_hall"),
    "drop its checksums": lambda m, i: m["recordings"][i % len(m["recordings"])].pop("files"),
    "alter a checksum": lambda m, i: m["recordings"][i % len(m["recordings"])]["files"].update(csv="0" * 64),
    "another format": lambda m, i: m.update(format=["my-tool/1", None, 3, "crowdsim-generat/1"][i % 4]),
    "move an entry": lambda m, i: m["recordings"][i % len(m["recordings"])].update(split="val"),
}


@given(st.lists(st.tuples(st.sampled_from(sorted(_MANIFEST_EDITS)), st.integers(0, 9)), max_size=3))
@settings(suppress_health_check=FUNC_SCOPED)
def test_only_a_manifest_that_vouches_for_its_folder_is_read(generated_set, tmp_path_factory, edits):
    """check_dataset (what train, eval and the bench call first) passes the data set as generated, and refuses
    it, naming the folder or its manifest.json, after any edit that makes the manifest no longer describe it."""
    import copy
    import shutil

    from detector.data.manifest import check_dataset

    root = tmp_path_factory.mktemp("m") / "ds"
    shutil.copytree(generated_set, root)
    original = json.loads((root / "manifest.json").read_text())
    m = copy.deepcopy(original)
    for what, i in edits:
        _MANIFEST_EDITS[what](m, i)
    (root / "manifest.json").write_text(json.dumps(m))
    event(", ".join(sorted({w for w, _ in edits})) or "as generated")
    ok, e = outcome(check_dataset, root, ["train", "test"])
    assert ok == (m == original), (edits, e)
    if not ok:
        assert str(root) in str(e) and isinstance(e, DatasetError)


_META_VALUES = st.one_of(st.integers(-2, 2000).map(str), st.sampled_from(["abc", "", " 5", "1e3", "5.0", "٣", "+5"]),
                         st.text(max_size=4))


@given(st.sampled_from(["DR-SPAAM", "DROW3", "DROW", "dr_spaam", "DROW7", "", "DR-AM"]), _META_VALUES, _META_VALUES,
       st.sampled_from(["none", "int8", "int4", ""]))
@example("DROW", "5", "17", "none").via("valid")
@example("DROW", "٣", "17", "none").via("a digit, not ASCII: int() reads it, the exporter never writes it")
@example("DROW3", " 1", "17", "int8").via("padded")
def test_onnx_metadata_is_accepted_only_as_the_exporter_writes_it(model, num_scans, window, quantization):
    """detector.runtime.onnx.check_metadata: a known model, whole numbers in range, a known quantization; else a
    one-line ValueError naming the file and the key."""
    from types import SimpleNamespace

    from detector.runtime.modelfile import MODEL_NAMES, canonical_model_name
    from detector.runtime.onnx import check_metadata

    meta = {"crowdsim.model": model, "crowdsim.num_scans": num_scans, "crowdsim.window_size": window,
            "crowdsim.quantization": quantization}
    props = [SimpleNamespace(key=k, value=v) for k, v in meta.items()]

    def whole(text: str, hi: int) -> bool:
        return text.isascii() and text.isdigit() and 1 <= int(text) <= hi

    known = model in MODEL_NAMES                      # exactly as the exporter writes it
    valid = known and whole(num_scans, 100) and whole(window, 1001) and quantization in ("none", "int8")
    ok, e = outcome(check_metadata, "m.onnx", props, ours=(ValueError,))
    assert ok == valid, (meta, e)
    if ok:
        assert canonical_model_name(e["crowdsim.model"]) in MODEL_NAMES
    else:
        assert str(e).startswith("m.onnx: metadata crowdsim.")
