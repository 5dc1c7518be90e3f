"""Issue 10, case by case: nothing silently wrong, every expected error one line before the work starts.

Each test is one finding of the issue; the oracle is the message a user gets (one line on stderr, naming
the file, option and value, exit status 2 or 130) and what is left on disk (nothing partial, nothing lost).
"""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from benchmarks.bench import cli as bench, methods as bench_methods, suite as bench_suite
from crowdsim import generate as gen
from dettrain_data import write_dataset
from detector.data import drow
from detector.eval import cli as eval_cli
from detector.train import trainer as T
from detector.runtime.checkpoint import CheckpointError, load_checkpoint
from testpaths import GOLDEN, REPO

DROW3 = GOLDEN / "golden_drow3_state.pt"
SPAAM = GOLDEN / "golden_dr_spaam_state.pt"

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def one_line(capsys, rc: int, prog: str, *needles: str, status: int = 2) -> str:
    """The single stderr line of a failed command (exit ``status``), which must contain every needle."""
    out, err = capsys.readouterr()
    assert rc == status, (rc, out, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err
    assert len(lines) == 1 and lines[0].startswith(f"{prog}: error: "), err
    assert lines[0].count(f"{prog}:") == 1, lines[0]
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("ffdata"), {"train": 2, "val": 1, "test": 1}, seed=4, num_scans=12)


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    """The real benchmark suite, simulated once into a private cache (about a second)."""
    cache = tmp_path_factory.mktemp("suitecache")
    root = bench_suite.ensure_suite(cache, progress=False, say=lambda m: None)
    return cache, root


def nan_checkpoint(tmp_path: Path) -> Path:
    state = torch.load(DROW3, weights_only=True)["model_state"]
    key = next(k for k, v in state.items() if v.is_floating_point() and v.dim() > 1)
    state[key] = state[key].clone()
    state[key].view(-1)[7] = float("nan")
    path = tmp_path / "nan.pt"
    torch.save({"model_state": state}, path)
    return path


TINY_BENCH = ["--strides", "1", "--max-scans", "3", "--burn-in", "2", "--no-shipped", "--quiet"]


# --- silently wrong or irreproducible ----------------------------------------------------------------------
def test_bench_and_eval_default_to_float32_and_say_so(suite, tmp_path, capsys, data):
    cache, _ = suite
    assert bench.parse_args(["--out", str(tmp_path / "o"), "--cache", str(cache)]).precision == "float32"
    assert eval_cli.parse_args([str(data), "--ckpt", str(DROW3), "--out", str(tmp_path)]).precision == "float32"
    assert bench.main([*TINY_BENCH, "--cache", str(cache), "--out", str(tmp_path / "f"), "--ckpt", f"d={DROW3}"]) == 0
    out = capsys.readouterr().out
    header = out.splitlines()[0]
    n = bench_suite.SUITES["default"].recordings
    assert header.startswith(f"crowdsim-bench: float32 on cpu, 1 torch thread; suite default v{bench_suite.SUITE_VERSION} "
                             f"({n} recordings, {3 * n} scans, {n} scored, ")
    rows = json.loads((tmp_path / "f" / "results.json").read_text())["results"]
    assert [r["method"] for r in rows] == ["d"] and rows[0]["precision"] == "float32"


def test_bench_bf16_rows_are_labelled(suite, tmp_path, capsys, monkeypatch):
    cache, _ = suite
    # the labelling is under test, not bf16 arithmetic (emulated on CPUs without bf16 units: minutes here)
    build = bench_methods.Method.build
    monkeypatch.setattr(bench_methods.Method, "build", lambda self, precision, *a: build(self, "float32", *a))
    assert bench.main([*TINY_BENCH, "--cache", str(cache), "--out", str(tmp_path), "--ckpt", f"d={DROW3}",
                       "--precision", "bfloat16"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("crowdsim-bench: bfloat16 on cpu")
    assert re.search(r"^sim\s+1\s+d \[bf16\]\s", out, re.M)
    rows = json.loads((tmp_path / "results.json").read_text())["results"]
    assert rows[0]["method"] == "d [bf16]" and rows[0]["precision"] == "bfloat16"


def test_damaged_suite_cache_is_re_simulated_never_scored(suite, tmp_path):
    cache, root = suite
    work = tmp_path / "cache"
    shutil.copytree(cache, work)
    wroot = bench_suite.suite_dir(work)
    manifest = (wroot / "manifest.json").read_bytes()
    victims = sorted((wroot / "test").glob("*.bag.csv"))
    victims[1].unlink()                                            # a deleted file
    data = victims[3].read_bytes()
    victims[3].write_bytes(data[: len(data) // 2])                 # a truncated file
    said = []
    assert bench_suite.ensure_suite(work, progress=False, say=said.append) == wroot
    assert len(said) == 2 and all("re-simulating it" in s for s in said)
    assert f"test/{victims[1].name[:-8]}: .bag.csv missing" in said[0]
    assert f"test/{victims[3].name[:-8]}: .bag.csv differs from what was written" in said[1]
    assert (wroot / "manifest.json").read_bytes() == manifest      # the same bytes as first simulated
    for a, b in zip(sorted((root / "test").iterdir()), sorted((wroot / "test").iterdir())):
        assert a.name == b.name and a.read_bytes() == b.read_bytes()
    said.clear()
    bench_suite.ensure_suite(work, progress=False, say=said.append)      # intact: nothing to say, nothing rewritten
    assert said == []


def test_suite_cache_without_checksums_or_readable_manifest_is_rebuilt(suite, tmp_path):
    cache, root = suite
    work = tmp_path / "cache"
    shutil.copytree(cache, work)
    wroot = bench_suite.suite_dir(work)
    m = json.loads((wroot / "manifest.json").read_text())
    for r in m["recordings"]:
        del r["files"]                                             # as an older crowdsim wrote it
    (wroot / "manifest.json").write_text(json.dumps(m))
    said = []
    bench_suite.ensure_suite(work, progress=False, say=said.append)
    assert said and "no checksums" in said[0]
    assert (wroot / "manifest.json").read_bytes() == (root / "manifest.json").read_bytes()
    (wroot / "manifest.json").write_text("{ truncated")
    said.clear()
    bench_suite.ensure_suite(work, progress=False, say=said.append)
    assert "cannot be read" in said[0] and "re-simulating" in said[0]
    assert (wroot / "manifest.json").read_bytes() == (root / "manifest.json").read_bytes()


def test_nan_checkpoint_refused_naming_it(data, tmp_path, capsys):
    bad = nan_checkpoint(tmp_path)
    with pytest.raises(CheckpointError, match=r"nan\.pt: non-finite values in model_state \S+ \(1 of \d+ values\)"):
        load_checkpoint(bad)
    rc = T.main(["--no-progress", str(data), "--model", "DROW3", "--out", str(tmp_path / "o.pt"), "--init-from",
                 str(bad)])
    one_line(capsys, rc, "crowdsim-train", "nan.pt", "non-finite")
    assert not (tmp_path / "o.pt").exists()
    rc = eval_cli.main([str(data), "--ckpt", str(bad), "--model", "DROW3", "--out", str(tmp_path / "e")])
    one_line(capsys, rc, "crowdsim-eval", "nan.pt", "non-finite")
    rc = bench.main([*TINY_BENCH, "--out", str(tmp_path / "b"), "--ckpt", f"x={bad}"])
    one_line(capsys, rc, "crowdsim-bench", "nan.pt", "non-finite")


def test_non_finite_loss_refused_before_the_step(data, tmp_path, monkeypatch):
    real = T.detection_loss
    calls = []

    def nan_on_third(*a):
        calls.append(1)
        loss, c, r = real(*a)
        return (loss * float("nan"), c, r) if len(calls) == 3 else (loss, c, r)

    monkeypatch.setattr(T, "detection_loss", nan_on_third)
    out = tmp_path / "n.pt"
    args = T.parse_args(["--no-progress", str(data), "--model", "DROW3", "--out", str(out), "--batch-size", "2",
                         "--crop-points", "16", "--checkpoint-every", "2", "--val-max-samples", "0"])
    with pytest.raises(ValueError, match=r"step 3: the loss is nan .*stopped before the optimizer step"):
        T.train(args)
    ck = load_checkpoint(out)                     # the step-2 checkpoint, finite, is what is left
    assert ck["global_step"] == 2


def _interrupted_generate(root: Path, monkeypatch, argv: list[str]) -> None:
    """A crowdsim-generate run that stops after its first recording (the second one's write fails)."""
    real, calls = drow.write_recording, []

    def flaky(*a, **k):
        calls.append(a[1])
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real(*a, **k)

    monkeypatch.setattr(drow, "write_recording", flaky)
    assert gen.main([str(root), *argv]) == 2
    monkeypatch.setattr(drow, "write_recording", real)


GEN_TINY = ["--recordings", "3", "--scans", "24", "--scenarios", "corridor", "--annotate", "all", "--seed", "2",
            "--no-progress"]


def test_train_and_eval_refuse_an_unfinished_data_set(tmp_path, monkeypatch, capsys):
    root = tmp_path / "ds"
    _interrupted_generate(root, monkeypatch, [*GEN_TINY, "--split", "0.67,0,0.33"])
    capsys.readouterr()
    assert (root / ".crowdsim-generate.json").exists() and not (root / "manifest.json").exists()
    rc = T.main(["--no-progress", str(root), "--model", "DROW3", "--out", str(tmp_path / "m.pt")])
    one_line(capsys, rc, "crowdsim-train", "an unfinished crowdsim-generate run",
             "1 of 2 planned recordings of the train and val splits are missing (sim_00001_corridor)",
             "run the same crowdsim-generate command again")
    rc = eval_cli.main([str(root), "--ckpt", str(DROW3), "--model", "DROW3", "--out", str(tmp_path / "e")])
    one_line(capsys, rc, "crowdsim-eval", "unfinished",
             "1 of 1 planned recordings of the test split are missing (sim_00002_corridor)", "run the same")
    assert not (tmp_path / "m.pt").exists() and not (tmp_path / "e").exists()


def test_train_and_eval_refuse_a_recording_missing_its_csv(tmp_path, capsys):
    root = tmp_path / "ds"
    assert gen.main([str(root), *GEN_TINY, "--split", "0.67,0,0.33"]) == 0
    capsys.readouterr()
    victim = sorted((root / "train").glob("*.bag.csv"))[0]
    victim.unlink()
    rc = T.main(["--no-progress", str(root), "--model", "DROW3", "--out", str(tmp_path / "m.pt")])
    one_line(capsys, rc, "crowdsim-train", f"train/{victim.name[:-8]}: .bag.csv missing",
             "run the crowdsim-generate command that made the data set again")
    (root / "test" / "sim_00002_corridor.bag.wp").write_text("0,[]\n")
    rc = eval_cli.main([str(root), "--ckpt", str(DROW3), "--model", "DROW3", "--out", str(tmp_path / "e")])
    one_line(capsys, rc, "crowdsim-eval", "test/sim_00002_corridor: .bag.wp differs from what was written")
    assert gen.main([str(root), *GEN_TINY, "--split", "0.67,0,0.33"]) == 0      # the same command repairs it
    assert "re-simulating it" in capsys.readouterr().err
    assert eval_cli.main([str(root), "--ckpt", str(DROW3), "--model", "DROW3", "--out", str(tmp_path / "e"),
                          "--no-progress"]) == 0


@pytest.mark.parametrize("argv, needles", [
    (["--burn-in", "100"], ["no annotated scan to score", "--burn-in = 100"]),
    (["--burn-in", "5", "--max-scans", "5"], ["--burn-in = 5 with --max-scans = 5: no scan would be scored"]),
    (["--strides", ""], ["--strides = ''", "no empty items"]),
    (["--strides", "1,,3"], ["--strides = '1,,3'", "no empty items"]),
    (["--strides", "0,2"], ["--strides = '0,2'", ">= 1"]),
    (["--stride", "0"], ["--stride = 0: must be >= 1"]),
    (["--device", "foo"], ["device 'foo': not a torch device"]),
    (["--methods", "DROW3"], ["--methods = 'DROW3': chooses shipped models, but --no-shipped leaves them out"]),
])
def test_bench_bad_options_one_line(suite, tmp_path, capsys, argv, needles):
    cache, _ = suite
    rc = bench.main(["--cache", str(cache), "--out", str(tmp_path / "o"), "--no-shipped", "--ckpt", f"d={DROW3}",
                     "--quiet", *argv])
    one_line(capsys, rc, "crowdsim-bench", *needles)
    assert not (tmp_path / "o").exists()


def test_bench_empty_methods_list(tmp_path, capsys):
    rc = bench.main(["--out", str(tmp_path / "o"), "--methods", ",", "--quiet"])
    one_line(capsys, rc, "crowdsim-bench", "--methods = ',': names no model")
    assert not (tmp_path / "o").exists()


def test_generate_warns_when_the_split_leaves_test_empty(tmp_path, capsys):
    args, config = gen.parse_args([str(tmp_path / "x"), "--recordings", "6"])
    assert gen.empty_split_warnings(config) == [
        "--split 0.8,0.1,0.1 of 6 recordings gives the test split no recording (its share is 0.6); use more "
        "--recordings or another --split"]
    assert gen.empty_split_warnings(gen.GenerateConfig(recordings=20)) == []
    assert gen.main([str(tmp_path / "y"), "--recordings", "6", "--scans", "2", "--scenarios", "corridor",
                     "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "crowdsim-generate: warning: --split 0.8,0.1,0.1 of 6 recordings gives the test split no recording" in err


# --- work lost at the end: every output path is checked first ----------------------------------------------
def test_eval_out_file_refused_before_the_work(data, tmp_path, capsys):
    f = tmp_path / "taken"
    f.write_text("x")
    rc = eval_cli.main([str(data), "--ckpt", str(DROW3), "--model", "DROW3", "--out", str(f)])
    one_line(capsys, rc, "crowdsim-eval", f"--out = '{f}': exists and is not a folder")
    assert f.read_text() == "x"


@pytest.mark.parametrize("make", [
    lambda t: t,                                       # an existing folder
    lambda t: t / "file.txt" / "x.rrd",                # below a file
    lambda t: t / "run.txt",                           # not a recording
])
def test_rerun_paths_refused_before_the_work(suite, tmp_path, capsys, make):
    (tmp_path / "file.txt").write_text("x")
    target = make(tmp_path)
    rc = bench.main([*TINY_BENCH, "--cache", str(suite[0]), "--out", str(tmp_path / "o"), "--ckpt", f"d={DROW3}",
                     "--rerun", str(target)])
    one_line(capsys, rc, "crowdsim-bench", f"--rerun = '{target}'")
    assert not (tmp_path / "o").exists()
    from crowdsim.cli import main as sim_main

    rc = sim_main(["--seconds", "600", "--no-progress", "--rerun", str(target)])
    one_line(capsys, rc, "crowdsim-sim", f"--rerun = '{target}'")


def test_train_out_folder_file_or_below_a_file_refused(data, tmp_path, capsys):
    base = ["--no-progress", str(data), "--model", "DROW3"]
    rc = T.main([*base, "--out", str(tmp_path)])
    one_line(capsys, rc, "crowdsim-train", f"--out = '{tmp_path}': is a folder")
    (tmp_path / "notes.txt").write_text("my notes")
    rc = T.main([*base, "--out", str(tmp_path / "notes.txt" / "x.pt")])
    one_line(capsys, rc, "crowdsim-train", "notes.txt is a file, not a folder")
    rc = T.main([*base, "--out", str(tmp_path / "notes.txt")])
    one_line(capsys, rc, "crowdsim-train", "exists and is not a readable checkpoint", "it is not overwritten")
    assert (tmp_path / "notes.txt").read_text() == "my notes"


# --- tracebacks and unclear messages ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def trained(data, tmp_path_factory):
    """A one-step DROW3 and DR-SPAAM training checkpoint of ours."""
    d = tmp_path_factory.mktemp("trained")
    T.train(T.parse_args(["--no-progress", str(data), "--model", "DROW3", "--out", str(d / "d3.pt"),
                          "--max-steps", "1", "--crop-points", "16", "--val-max-samples", "0"]))
    return d / "d3.pt"


def test_train_errors_are_one_line(data, trained, tmp_path, capsys):
    base = ["--no-progress", str(data), "--model", "DROW3", "--crop-points", "16", "--val-max-samples", "0"]
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(trained.read_bytes()[:5000])
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    cases = [
        ([*base, "--out", str(trunc), "--resume"], ["trunc.pt", "truncated or damaged"]),
        ([*base, "--out", str(tmp_path / "a.pt"), "--init-from", str(trunc)], ["trunc.pt", "truncated or damaged"]),
        ([*base, "--out", str(tmp_path / "a.pt"), "--init-from", str(empty)], ["empty.pt", "empty (0 bytes)"]),
        ([*base, "--out", str(tmp_path / "a.pt"), "--init-from", str(SPAAM)],
         ["golden_dr_spaam_state.pt does not fit DrowNet", "unexpected keys: gate."]),
        (["--no-progress", str(tmp_path / "nowhere"), "--out", str(tmp_path / "a.pt")],
         ["DATA_DIR = ", "nowhere", "no such folder"]),
        ([*base, "--out", str(trained), "--resume", "--batch-size", "3"], ["--resume:", "batch_size"]),
        ([*base, "--out", str(tmp_path / "a.pt"), "--lr-start", "nan"], ["--lr-start = nan: must be a finite"]),
        ([*base, "--out", str(tmp_path / "a.pt"), "--lr-end", "1"], ["--lr-end = 1.0: must be <= 0.001"]),
        ([str(data), "--model", "FOO"], ["--model = 'FOO': must be one of DR-SPAAM, DROW3, DROW"]),
        ([*base, "--out", str(trained)], ["holds a checkpoint", "--resume continues"]),
        ([*base, "--device", "gpu"], ["--device = 'gpu'"]),
    ]
    for argv, needles in cases:
        one_line(capsys, T.main(argv), "crowdsim-train", *needles)
    assert not (tmp_path / "a.pt").exists()


def test_train_malformed_csv_line_before_the_first_step(tmp_path, capsys):
    root = write_dataset(tmp_path / "d", {"train": 2}, seed=1, num_scans=10)
    csv = sorted((root / "train").glob("*.bag.csv"))[1]
    lines = csv.read_text().splitlines(keepends=True)
    lines[6] = lines[6].replace(",", ",x", 1)
    csv.write_text("".join(lines))
    rc = T.main(["--no-progress", str(root), "--model", "DROW3", "--out", str(tmp_path / "m.pt")])
    line = one_line(capsys, rc, "crowdsim-train", f"{csv}: line 7: not a number")
    assert not (tmp_path / "m.pt").exists(), line


def test_unreadable_checkpoints_say_why(tmp_path):
    cases = {b"": "the file is empty (0 bytes)", b"hello, I am text\n": "not a torch checkpoint: a text file",
             bytes(range(256)) * 4: "not a torch checkpoint: unrecognised bytes",
             DROW3.read_bytes()[:-100]: "the file is truncated or damaged"}
    for i, (content, why) in enumerate(cases.items()):
        p = tmp_path / f"c{i}.pt"
        p.write_bytes(content)
        with pytest.raises(CheckpointError) as e:
            load_checkpoint(p)
        msg = str(e.value)
        assert msg.startswith(f"checkpoint {p}: ") and why in msg and "\n" not in msg
        assert "weights_only=False" not in msg
    flipped = bytearray(DROW3.read_bytes())
    flipped[len(flipped) // 2] ^= 0xFF                 # one damaged byte inside a tensor
    (tmp_path / "flip.pt").write_bytes(bytes(flipped))
    with pytest.raises(CheckpointError, match="fails its CRC check"):
        load_checkpoint(tmp_path / "flip.pt")


def test_eval_stride_message_names_the_program_once(data, tmp_path, capsys):
    rc = eval_cli.main([str(data), "--ckpt", str(DROW3), "--out", str(tmp_path), "--stride", "0"])
    assert one_line(capsys, rc, "crowdsim-eval") == "crowdsim-eval: error: --stride = 0: must be >= 1"


def test_sim_seed_and_shipped_scenario_and_robotless_json(tmp_path, capsys):
    from crowdsim.cli import main as sim_main

    one_line(capsys, sim_main(["--seed", "-5", "--no-progress"]), "crowdsim-sim", "--seed = -5: must be >= 0")
    assert sim_main(["--scenario", "lobby", "--seconds", "0.2", "--no-progress"]) == 0
    assert capsys.readouterr().out.startswith("crowdsim-sim: lobby (seed 0, 8 pedestrians)")
    room = {"name": "room", "map": {"boundary": [[-3, -3], [5, -3], [5, 4], [-3, 4]], "circles": [[0, 0, 0.5]]},
            "regions": [{"name": "all", "box": [-2, -2, 4, 3]}],
            "pedestrians": [{"start": [1.0, 0.5], "regions": ["all"]}]}
    (tmp_path / "room.json").write_text(json.dumps(room))
    assert sim_main(["--scenario", str(tmp_path / "room.json"), "--seconds", "0.2", "--no-progress"]) == 0
    from crowdsim.sim.scenario import load_scenario

    s = load_scenario(tmp_path / "room.json")
    assert s.robot.start == (1.5, -0.25, 0.0) and s.robot.controller == "parked"   # nearest free grid point


def test_bench_ctrl_c_is_one_line_and_130(suite, tmp_path):
    """A real Ctrl-C (SIGINT) during the detectors' run: status 130, one line, the cache intact."""
    cache, root = suite
    before = (root / "manifest.json").read_bytes()
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    p = subprocess.Popen([sys.executable, "-m", "benchmarks.bench.cli", "--cache", str(cache), "--out",
                          str(tmp_path / "o"), "--strides", "1,2,3,4,5", "--quiet"], cwd=REPO, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    header = p.stdout.readline()                       # printed just before the detectors run
    assert header.startswith("crowdsim-bench: float32")
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert err.strip() == ("crowdsim-bench: interrupted; nothing was written to --out; the simulated suite stays "
                           "cached") and "Traceback" not in err
    assert not (tmp_path / "o").exists() and (root / "manifest.json").read_bytes() == before


@pytest.mark.parametrize("to", ["group", "parent"])
def test_generate_ctrl_c_with_two_workers_stops_at_once(tmp_path, to):
    """SIGINT while two workers simulate long recordings, to the whole process group (Ctrl-C at a terminal) or
    to the command alone (``kill -INT``: before the fix it then waited for the recordings in flight, 45 s in a
    measured run): the command exits 130 without waiting for them, and no worker is left."""
    out = tmp_path / "g"
    p = subprocess.Popen([sys.executable, "-m", "crowdsim.generate", str(out), "--recordings", "2", "--scans",
                          "100000", "--workers", "2", "--split", "1,0,0", "--scenarios", "corridor"], cwd=REPO,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    seen = ""
    while not re.search(r"\| *[1-9]\d*/200000 ", seen):   # the bar has moved: the workers are simulating
        seen += p.stderr.read(1)
        assert p.poll() is None, seen
    if to == "group":
        os.killpg(p.pid, signal.SIGINT)
    else:
        p.send_signal(signal.SIGINT)
    err = seen + p.communicate(timeout=60)[1]
    assert p.returncode == 130 and "Traceback" not in err
    assert err.rstrip().endswith("crowdsim-generate: interrupted; finished recordings are kept, run the same "
                                 "command again to resume")
    # it did not wait for the recordings in flight (deterministically, without a clock): had it waited, they
    # would have been simulated to their end and written (a .csv each, checked below), and the bar would
    # have reached its total; it stopped far short of it (the recordings need minutes, the timeout above is
    # only the guard against a hang)
    counts = [int(c) for c in re.findall(r"\| *(\d+)/200000 ", err)]
    assert counts and max(counts) < 200000, counts
    # a worker may still be on its way out (``[python]``: exiting, its command line gone) when ps looks:
    # give the group a few seconds to be gone, which is still "at once" beside minutes of simulation
    deadline = time.monotonic() + 5.0
    while True:
        ps = subprocess.run(["ps", "-o", "stat=,cmd=", "-g", str(p.pid)], capture_output=True, text=True).stdout
        alive = [ln for ln in ps.splitlines() if ln.strip() and not ln.strip().startswith("Z")]   # zombies are dead
        if not alive or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    assert alive == []
    assert list(out.glob("*/*.bag.csv")) == []


# --- what a user misses -------------------------------------------------------------------------------------
def test_bench_header_names_precision_device_threads_suite_and_size(suite, tmp_path, capsys):
    cache, _ = suite
    assert bench.main(["--cache", str(cache), "--out", str(tmp_path), "--no-shipped", "--ckpt", f"d={DROW3}",
                       "--strides", "1", "--max-scans", "5", "--quiet"]) == 0
    header = capsys.readouterr().out.splitlines()[0]
    n = bench_suite.SUITES["default"].recordings
    m = re.fullmatch(rf"crowdsim-bench: float32 on cpu, 1 torch thread; suite default v{bench_suite.SUITE_VERSION} "
                     rf"\({n} recordings, {5 * n} scans, {n} scored, (\d+) of (\d+) persons counted; >= 3 beams\); "
                     r"strides 1; 1 methods; the first 4 scans of each recording burn-in", header)
    assert m and 0 < int(m.group(1)) < int(m.group(2)), header


def test_eval_progress_counts_scans(data):
    from detector.eval.streaming import predict_recording, scans_fed

    class Count:
        n = 0

        def reset(self):
            pass

        def check_scan(self, s):
            return np.asarray(s, np.float32)

        def observe(self, s):
            Count.n += 1

        def predict(self, s):
            Count.n += 1
            return np.zeros(len(s), np.float32), np.zeros((len(s), 2), np.float32)

    rec = drow.read_recording(sorted((data / "train").glob("*.bag.csv"))[0])
    for stride, context in ((1, 1), (2, 5), (3, 0), (1, 0)):
        Count.n = 0
        predict_recording(Count(), rec, stride=stride, context=context)
        assert scans_fed(rec, stride, context) == Count.n


def test_generate_progress_arrives_before_a_recording_ends(tmp_path):
    config = gen.GenerateConfig(recordings=2, scans=300, scenarios=("corridor",), split=(1, 0, 0), seed=1)
    plans = gen.plan_recordings(config)
    events = []
    gen._run_local(plans, tmp_path, 2, lambda t: events.append(("done", t["name"])),
                   lambda name, n: events.append(("tick", name, n)))
    for p in plans:
        i = events.index(("done", p.name))
        ticks = [e[2] for e in events[:i] if e[0] == "tick" and e[1] == p.name]
        assert ticks and sum(ticks) <= p.num_scans        # some progress before it ended, never more than it has
    ticked = []
    gen.run_recording(plans[0], str(tmp_path / "one"), ticked.append)
    assert ticked == [1] * 300


def test_init_from_says_so(data, trained, tmp_path, capsys):
    assert T.main(["--no-progress", str(data), "--model", "DROW3", "--out", str(tmp_path / "ft.pt"), "--init-from",
                   str(trained), "--max-steps", "1", "--crop-points", "16", "--val-max-samples", "0"]) == 0
    err = capsys.readouterr().err
    assert f"crowdsim-train: initialised from {trained} (DROW3 weights, step 1)" in err
    assert "crowdsim-train: DROW3 (T=1) in fp32 on cpu, 1 torch thread;" in err


def test_help_shows_each_default_once():
    import argparse

    from crowdsim.cli import _parser as sim_parser

    texts = {}
    for name, parser in (("bench", bench._parser()), ("eval", eval_cli.build_parser()), ("train", T.build_parser()),
                         ("generate", gen._parser()), ("sim", sim_parser())):
        texts[name] = parser.format_help()
        assert "(default: None)" not in texts[name]
        assert not re.search(r"\(default: [^)]*\)\s*\(default:", texts[name]), name
        for action in parser._actions:
            if action.required:
                assert "default" not in (action.help or ""), (name, action.dest)
            if action.option_strings and not isinstance(action, argparse._HelpAction):
                assert action.help, (name, action.dest)
    flat = {k: " ".join(v.split()) for k, v in texts.items()}
    assert "--stride STRIDE temporal stride to test (stride 1 is always added) (default: 3)" in flat["bench"]
    assert "--precision {float32,bfloat16,int8} the networks' arithmetic" in flat["bench"]
    assert "(default: float32)" in flat["bench"] and "(default: float32)" in flat["eval"]
    assert "DROW: scans fused (default: checkpoint's, else 5) " in flat["eval"]
    assert "--workers WORKERS DataLoader worker processes (default: 0)" in flat["train"]


def test_shipped_scanner_example_loads_by_name_and_path():
    from crowdsim.sensor.scanner import ScannerSpec, example_scanners, get_scanner

    assert "utm30lx_like" in example_scanners()
    spec = get_scanner("utm30lx_like")
    assert spec == ScannerSpec.from_file(REPO / "crowdsim" / "sensor" / "scanners" / "utm30lx_like.toml")
    assert (spec.num_beams, round(np.degrees(spec.fov), 9), spec.scan_rate) == (1081, 270.0, 40.0)


def test_png_has_scale_bar_time_and_legend(tmp_path):
    from PIL import Image

    from crowdsim.cli import main as sim_main
    from crowdsim.io.render import SCALE_BAR_COLOR, TopDownRenderer, annotate, scale_bar_length

    r = TopDownRenderer((0, 0, 19.9, 10), np.zeros((0, 2, 2)), px_per_m=20.0, margin=0.05)
    frame = np.full((r.height, r.width, 3), 255, np.uint8)
    img = annotate(frame, r, time_s=3.2)
    assert scale_bar_length(r.width, r.scale) == 5.0 and r.width == 401
    np.testing.assert_array_equal(img[: r.height], frame)                      # the map itself untouched
    bar = np.all(img[r.height + 14] == SCALE_BAR_COLOR, axis=1)
    assert np.flatnonzero(bar[:120]).tolist() == list(range(8, 108))           # 5 m at 20 px/m: 100 px
    assert img.shape[0] > r.height + 30                                        # room for the legend rows
    assert sim_main(["--seconds", "0.16", "--no-progress", "--png", str(tmp_path / "s.png")]) == 0
    png = np.asarray(Image.open(tmp_path / "s.png").convert("RGB"))
    assert png.shape[0] > png.shape[1] * 0.5 and np.any(np.all(png == SCALE_BAR_COLOR, axis=2))


def test_packaging_and_ignore_rules():
    import tomllib

    py = tomllib.loads((REPO / "pyproject.toml").read_text())
    assert py["project"]["license"] == "MIT"                                   # SPDX string, not the table
    assert any(r.startswith("setuptools>=77") for r in py["build-system"]["requires"])
    assert "/bench_out/" in (REPO / ".gitignore").read_text().splitlines()
    readme = (REPO / "README.md").read_text()
    ci = (REPO / ".ci" / "run").read_text()
    assert "make test" in ci and "make test    #" in readme                    # CI runs the README's command


def test_torch_install_falls_back_when_the_cpu_index_is_unreachable(tmp_path):
    import socket
    import threading
    from http.server import HTTPServer, SimpleHTTPRequestHandler

    script = REPO / "tools" / "install_torch.py"
    with socket.socket() as s:                         # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        dead = s.getsockname()[1]
    r = subprocess.run([sys.executable, script, "--python", "PY", "--index", f"http://127.0.0.1:{dead}/whl",
                        "--dry-run", "--timeout", "5"], capture_output=True, text=True, check=True)
    assert "is not reachable" in r.stdout and r.stdout.splitlines()[-1] == "PY -m pip install -q torch==2.13.0"
    (tmp_path / "torch").mkdir()                        # a reachable index: a local server with a torch/ page
    (tmp_path / "torch" / "index.html").write_text("<a href='torch-2.13.0+cpu.whl'>torch</a>")

    class Quiet(SimpleHTTPRequestHandler):
        def __init__(self, *a, **k):
            super().__init__(*a, directory=str(tmp_path), **k)

        def log_message(self, *a):
            pass

    server = HTTPServer(("127.0.0.1", 0), Quiet)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}"
        r = subprocess.run([sys.executable, script, "--python", "PY", "--index", url, "--dry-run"],
                           capture_output=True, text=True, check=True)
    finally:
        server.shutdown()
    assert "is reachable" in r.stdout
    assert r.stdout.splitlines()[-1] == f"PY -m pip install -q torch==2.13.0 --index-url {url}"
    dry = subprocess.run(["make", "-n", "-B", "VENV=/nonexistent-venv", f"TORCH_INDEX=http://127.0.0.1:{dead}",
                          "/nonexistent-venv/.installed-stamp"], cwd=REPO, capture_output=True, text=True, check=True)
    assert (f"/nonexistent-venv/bin/python tools/install_torch.py --python /nonexistent-venv/bin/python --index "
            f'"http://127.0.0.1:{dead}" --spec "torch==2.13.0"') in dry.stdout
