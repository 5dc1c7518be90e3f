"""crowdsim-generate: configuration, determinism across workers and backends, resume, errors, file contents."""
from __future__ import annotations

import errno
import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from crowdsim import generate as gen
from crowdsim.generate import GenerateConfig, Randomisation, annotated_scan_mask, main, plan_recordings, split_counts
from detector.data import drow

# A small data set: 3 recordings (2 train, 1 val... by the split below), 40 scans each, sparse annotation.
ARGS = ["--recordings", "3", "--scans", "40", "--scenarios", "hall,aisle", "--split", "0.67,0.33,0",
        "--seed", "7", "--no-progress"]


def tree_hashes(root: Path) -> dict[str, str]:
    """sha256 of every file under root except the run log (run details, not data)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "run_log.json"}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> tuple[Path, dict[str, str]]:
    out = tmp_path_factory.mktemp("gen") / "ds"
    assert main([str(out), *ARGS, "--workers", "1"]) == 0
    return out, tree_hashes(out)


# --- configuration ---------------------------------------------------------------------------------------
def test_split_counts_and_sparse_annotation():
    assert split_counts(20, (0.8, 0.1, 0.1)) == [16, 2, 2]
    assert split_counts(3, (0.8, 0.1, 0.1)) == [3, 0, 0]
    assert split_counts(7, (0.5, 0.25, 0.25)) == [3, 2, 2]   # largest remainders: .75, .75 > .5
    m = annotated_scan_mask(1000, "drow")
    idx = np.flatnonzero(m)
    assert len(idx) == 60 and m.mean() == 0.06
    assert idx[:3].tolist() == [0, 5, 10] and idx[19] == 95 and idx[20] == 400 and idx[-1] == 895
    assert annotated_scan_mask(400, "drow").mean() == 0.05     # DROW: 5% of scans
    assert annotated_scan_mask(7, "all").all()


@pytest.mark.parametrize("kwargs, match", [
    ({"split": (0.5, 0.2, 0.1)}, "split"),
    ({"annotate": "sometimes"}, "annotate"),
    ({"robot": "flying"}, "robot"),
    ({"recordings": 0}, "recordings"),
    ({"scenarios": ()}, "scenarios"),
    ({"min_beams": -1}, "min_beams"),
])
def test_bad_configuration_names_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GenerateConfig(**kwargs)


def test_bad_randomisation_range():
    with pytest.raises(ValueError, match=r"'density' = \(2.0, 1.0\): min 2 is greater than max 1"):
        Randomisation(density=(2.0, 1.0))
    with pytest.raises(ValueError, match=r"'dropout' = \(0.0, 1.5\): must lie within \[0, 0.5\]"):
        Randomisation(dropout=(0.0, 1.5))


def test_recording_seeds_depend_only_on_seed_and_index():
    a = plan_recordings(GenerateConfig(recordings=5, scans=10, seed=3))
    b = plan_recordings(GenerateConfig(recordings=9, scans=10, seed=3))
    c = plan_recordings(GenerateConfig(recordings=5, scans=10, seed=4))
    for pa, pb in zip(a, b):
        assert (pa.scenario_seed, pa.world_seed, pa.params) == (pb.scenario_seed, pb.world_seed, pb.params)
    assert a[0].world_seed != c[0].world_seed
    assert len({p.world_seed for p in a}) == 5
    r = GenerateConfig().randomisation
    for p in a:
        assert r.noise[0] <= p.scanner.noise_sigma <= r.noise[1]
        assert p.scanner.range_bias == p.params["bias"] and p.scanner.dropout_prob == p.params["dropout"]


def test_command_line_defaults_are_the_config_defaults():
    args = gen._parser().parse_args(["out"])
    assert gen.config_from_args(args) == GenerateConfig()
    args = gen._parser().parse_args(["out", "--noise", "none", "--bias=-0.01,0.02", "--density", "1"])
    r = gen.config_from_args(args).randomisation
    assert r.noise is None and r.bias == (-0.01, 0.02) and r.density == (1.0, 1.0)


def test_defaults_look_like_drow():
    c = GenerateConfig()
    assert c.scanner == "drow" and c.annotate == "drow"
    assert c.scenarios == ("care_aisle", "care_dayroom", "care_junction")      # DROW: a care facility
    assert c.randomisation.density == (0.6, 1.2)
    plans = plan_recordings(c)
    assert [sum(p.split == s for p in plans) for s in gen.SPLITS] == [16, 2, 2]
    assert 0.1 <= np.mean([p.moving for p in plans]) <= 0.5         # mostly parked, some driving slowly


# --- the data set ----------------------------------------------------------------------------------------
def test_files_manifest_and_sidecar(dataset):
    out, _ = dataset
    man = json.loads((out / "manifest.json").read_text())
    assert man["config"]["recordings"] == 3 and man["seed"] == 7 and man["crowdsim_version"]
    assert [man["splits"][s]["recordings"] for s in gen.SPLITS] == [2, 1, 0]
    assert man["splits"]["train"]["scans"] == 80 and man["splits"]["train"]["annotated_scans"] == 16
    for rec in man["recordings"]:
        prefix = out / rec["split"] / f"{rec['name']}.bag"
        r = drow.read_recording(prefix)
        assert r.num_scans == 40 and r.num_beams == 450
        assert r.annotated_seqs.tolist() == list(range(0, 40, 5))
        assert r.odometry.shape == (40, 5)
        assert np.all(np.diff(r.times) > 0) and r.times[-1] < 40 * 0.08 + 1e-9
        sc = drow.read_sidecar(prefix, "labels.npz")
        assert sc["beam_object"].shape == (40, 450) and sc["beam_part"].dtype == np.int8
        # every written agent is in the DROW file of its class, at the same (r, phi), in order
        for cls, lists in ((0, r.persons), (1, r.walkers), (2, r.wheelchairs)):
            for i, seq in enumerate(r.annotated_seqs):
                m = (sc["agent_seq"] == seq) & (sc["agent_class"] == cls) & sc["agent_written"]
                np.testing.assert_array_equal(lists[i], sc["agent_rphi"][m])
        assert rec["persons"] == int(((sc["agent_class"] == 0) & sc["agent_written"]).sum())
        assert np.all(np.abs(sc["agent_rphi"][:, 1]) <= np.radians(112.25) + 1e-12)
        assert np.all(sc["agent_rphi"][:, 0] <= 15.0)
        # beams that hit an agent have its id; the beam count in the sidecar is the number of such beams
        returned = sc["beam_return"] == 0
        for seq, aid, beams in zip(sc["agent_seq"], sc["agent_id"], sc["agent_beams"]):
            assert int(((sc["beam_object"][seq] == aid) & returned[seq]).sum()) == beams
        # why each beam returned nothing: exactly the no-return readings have a cause
        np.testing.assert_array_equal(returned, r.scans != np.float32(29.96))
    log = json.loads((out / "run_log.json").read_text())
    assert log["workers"] == 1 and log["recordings_simulated"] == 3


def test_workers_two_gives_identical_bytes(dataset, tmp_path):
    out, ref = dataset
    out2 = tmp_path / "ds2"
    assert main([str(out2), *ARGS, "--workers", "2"]) == 0
    assert tree_hashes(out2) == ref
    assert json.loads((out2 / "run_log.json").read_text())["workers"] == 2


def test_resume_regenerates_only_the_missing_recording(dataset, tmp_path, capsys):
    out, ref = dataset
    copy = tmp_path / "ds"
    shutil.copytree(out, copy)
    victim = sorted(copy.glob("*/*.bag.csv"))[1]
    victim.unlink()
    before = {p: p.stat().st_mtime_ns for p in copy.rglob("*.bag.*")}
    assert main([str(copy), *ARGS]) == 0
    assert tree_hashes(copy) == ref
    log = json.loads((copy / "run_log.json").read_text())
    assert log["recordings_simulated"] == 1 and log["recordings_skipped"] == 2
    stem = victim.name[:-len(".csv")]
    for p, t in before.items():      # the other recordings were not rewritten
        if not p.name.startswith(stem):
            assert p.stat().st_mtime_ns == t
    assert "1 recordings simulated, 2 already there" in capsys.readouterr().out


def test_full_disk_is_a_clear_error_and_keeps_finished_work(dataset, tmp_path, monkeypatch, capsys):
    out, ref = dataset
    real = drow.write_recording
    calls = []

    def flaky(*a, **k):
        calls.append(a[1])
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, "No space left on device", str(Path(a[0]) / f"{a[1]}.bag.csv"))
        return real(*a, **k)

    monkeypatch.setattr(drow, "write_recording", flaky)
    target = tmp_path / "full"
    assert main([str(target), *ARGS]) == 2
    err = capsys.readouterr().err
    assert "crowdsim-generate: error:" in err and "the disk is full" in err and "run the same command again" in err
    first = target / "train" / f"{calls[0]}.bag.csv"
    assert first.exists() and not (target / "manifest.json").exists()
    monkeypatch.setattr(drow, "write_recording", real)
    assert main([str(target), *ARGS]) == 0
    assert tree_hashes(target) == ref


@pytest.mark.parametrize("extra, match", [
    (["--split", "0.5,0.2"], "split"),
    (["--density", "2,1"], "density"),
    (["--scenarios", "moon"], "moon"),
    (["--scanner", "nope.toml"], "nope.toml"),
    (["--annotate", "some"], "invalid choice"),
    (["--workers", "0"], "workers"),
])
def test_bad_options_exit_2_with_a_message(tmp_path, capsys, extra, match):
    assert main([str(tmp_path / "x"), "--no-progress", *extra]) == 2
    assert match in capsys.readouterr().err


def test_a_different_configuration_in_the_same_folder_is_refused(dataset, tmp_path, capsys):
    out, _ = dataset
    copy = tmp_path / "ds"
    shutil.copytree(out, copy)
    assert main([str(copy), *ARGS[:-1], "--scans", "41", "--no-progress"]) == 2
    assert "different configuration (differs in: scans)" in capsys.readouterr().err


def test_min_beams_drops_poorly_seen_agents(tmp_path):
    out = tmp_path / "mb"
    cfg = GenerateConfig(recordings=1, scans=20, scenarios=("aisle",), split=(1, 0, 0), annotate="all",
                         min_beams=3, seed=1)
    res = gen.generate(out, cfg, progress=False)
    prefix = out / "train" / f"{res.plans[0].name}.bag"
    sc = drow.read_sidecar(prefix, "labels.npz")
    assert np.array_equal(sc["agent_written"], sc["agent_beams"] >= 3)
    r = drow.read_recording(prefix)
    assert r.num_annotated == 20
    n_written = sum(len(x) for pl in (r.persons, r.walkers, r.wheelchairs) for x in pl)
    assert n_written == int(sc["agent_written"].sum()) < len(sc["agent_written"])


def test_ray_backend_gives_identical_bytes(dataset, tmp_path):
    ray = pytest.importorskip("ray")
    out, ref = dataset
    out2 = tmp_path / "ray"
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        assert main([str(out2), *ARGS, "--backend", "ray", "--workers", "2"]) == 0
    finally:
        ray.shutdown()
    assert tree_hashes(out2) == ref
    assert json.loads((out2 / "run_log.json").read_text())["backend"] == "ray"


def test_the_default_scenes_have_physical_no_returns(tmp_path):
    """Issue 9: at least 90 % of no-return beams have a physical cause in the sidecar (random dropout
    under 10 %), on the generator's default care scenes."""
    from detector.data.labels import PHYSICAL_NO_RETURN, ReturnCause
    out = tmp_path / "ds"
    assert main([str(out), "--recordings", "3", "--scans", "60", "--split", "1,0,0", "--seed", "2024",
                 "--no-progress", "--workers", "1"]) == 0
    causes = np.concatenate([drow.read_sidecar(p.with_suffix(""), "labels.npz")["beam_return"].ravel()
                             for p in sorted((out / "train").glob("*.bag.csv"))])
    none = causes[causes != ReturnCause.RETURNED]
    assert 0.03 < none.size / causes.size < 0.3
    physical = np.isin(none, [int(c) for c in PHYSICAL_NO_RETURN])
    assert physical.mean() >= 0.9
    assert (none == ReturnCause.DROPOUT).mean() < 0.1
    assert {int(ReturnCause.GLASS), int(ReturnCause.TOO_DARK), int(ReturnCause.OUT_OF_RANGE)} <= set(none.tolist())


def test_mcap_bags_beside_the_drow_files(tmp_path):
    """--mcap: one ROS 2 bag per recording, listed in the manifest, byte-identical with two workers, and
    rebuilt (identically) when it is missing."""
    args = ["--recordings", "2", "--scans", "12", "--scenarios", "hall,aisle", "--split", "1,0,0", "--seed", "3",
            "--mcap", "--no-progress"]
    one, two = tmp_path / "one", tmp_path / "two"
    assert main([str(one), *args]) == 0
    assert main([str(two), *args, "--workers", "2"]) == 0
    ref = tree_hashes(one)
    assert tree_hashes(two) == ref
    man = json.loads((one / "manifest.json").read_text())
    assert man["config"]["mcap"] is True
    bags = [rec["mcap"] for rec in man["recordings"]]
    assert bags == [f"train/{rec['name']}.bag.mcap" for rec in man["recordings"]]
    assert all((one / b).is_file() and (one / b).read_bytes()[:8] == b"\x89MCAP0\r\n" for b in bags)
    (one / bags[1]).unlink()
    assert main([str(one), *args]) == 0
    assert tree_hashes(one) == ref
    assert json.loads((one / "run_log.json").read_text())["recordings_simulated"] == 1
    assert "mcap" not in GenerateConfig().to_dict()          # data sets from before the option still resume


# --- issue 26: sizes bounded before work, nothing left by a failed start, never a foreign folder ------------
TINY = ["--recordings", "2", "--scans", "6", "--scenarios", "corridor", "--split", "1,0,0", "--no-progress"]


def _err_line(capsys, *needles):
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines and lines[-1].startswith("crowdsim-generate: error: "), lines
    for n in needles:
        assert n in lines[-1], lines[-1]
    return lines


@pytest.mark.parametrize("extra, needles", [
    (["--scans", "99999999999999999999"], ["--scans = 99999999999999999999: must be <= 1,000,000"]),
    (["--recordings", "100000"], ["--recordings = 100000: must be <= 99,999"]),
    (["--scans", "300000", "--scanner", "jrdb_like"], ["--scans = 300000", "327,300,000 readings per recording",
                                                        "must be <= 100,000,000"]),
    (["--scanner", "{huge}"], ["huge.toml", "'num_beams' = 100000000000: must be <= 100,000"]),
    (["--scenarios", "hall,,crossing"], ["--scenarios = 'hall,,crossing': item 2 is empty"]),
    (["--dropout", "1,1"], ["--dropout = (1.0, 1.0): must lie within [0, 0.5]"]),
])
def test_sizes_and_lists_are_refused_before_the_banner(tmp_path, capsys, extra, needles):
    """Issue 26 classes 2, 5 and 11: sizes that failed after the banner (leaving the plan file that then refused
    the corrected command), an empty --scenarios item dropped, --dropout 1,1 blanking every reading."""
    huge = tmp_path / "huge.toml"
    huge.write_text("num_beams = 100000000000\nangle_increment = 1e-12\n")
    out = tmp_path / "out"
    assert main([str(out), *TINY, *[a.replace("{huge}", str(huge)) for a in extra]]) == 2
    lines = _err_line(capsys, *needles)
    assert len(lines) == 1                                  # no banner: refused before it
    assert not out.exists()


def test_a_failed_fresh_start_leaves_nothing_and_the_retry_runs(tmp_path, capsys, monkeypatch):
    """Issue 26 class 2: a run that failed before any recording was complete left OUT/.crowdsim-generate.json,
    which then refused the corrected command ("differs in: scans"). Now it leaves nothing, not even OUT."""
    def broken(plan, tick=None):
        raise MemoryError("Unable to allocate 88.8 PiB")

    monkeypatch.setattr(gen, "simulate_recording", broken)
    out = tmp_path / "new" / "out"
    assert main([str(out), *TINY]) == 2
    _err_line(capsys, "Unable to allocate")
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    assert main([str(out), *TINY[:3], "7", *TINY[4:]]) == 0               # another --scans: a fresh start
    assert json.loads((out / "manifest.json").read_text())["config"]["scans"] == 7


def test_foreign_folders_are_refused_and_its_own_continued(dataset, tmp_path, capsys):
    """Issue 26 class 9: pointed at an existing DROW folder or a user's folder, generate mixed its recordings
    in. A folder with files and no manifest or plan of crowdsim-generate is refused; its own is continued."""
    drow_like = tmp_path / "DROW-v2"
    drow.write_recording(drow_like / "train", "lab", np.arange(3), np.arange(3) * 0.08, np.ones((3, 450)), None, [])
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    for folder in (drow_like, mine, drow_like / "train"):
        before = sorted(p.name for p in folder.rglob("*"))
        assert main([str(folder), *TINY]) == 2
        _err_line(capsys, f"OUT = {str(folder)!r}: holds other files", "is no data set of crowdsim-generate")
        assert sorted(p.name for p in folder.rglob("*")) == before
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main([str(empty), *TINY]) == 0                              # an empty folder is a new one
    root, hashes = dataset
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    assert main([str(copy), *ARGS]) == 0                               # its own manifest: continued
    assert tree_hashes(copy) == hashes


def test_a_symlink_loop_is_named_as_one(tmp_path, capsys):
    """Issue 26 class 10: a symlink loop was called "File exists ... free space"."""
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    assert main([str(loop), *TINY]) == 2
    _err_line(capsys, f"OUT = {str(loop)!r}: {loop} is a symbolic link loop")


def test_a_binary_scenario_file_is_named(tmp_path, capsys):
    binary = tmp_path / "scene.toml"
    binary.write_bytes(b"\xff\xfe\x00binary")
    assert main([str(tmp_path / "out"), *TINY[:4], "--scenarios", f"hall,{binary}", "--no-progress"]) == 2
    _err_line(capsys, f"{binary}: not a text scenario file: byte 0 (b'\\xff') is not UTF-8")
    assert not (tmp_path / "out").exists()
