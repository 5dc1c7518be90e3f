"""crowdsim-sim, in-process on short runs."""
from __future__ import annotations

from importlib.metadata import entry_points

import numpy as np
import pytest
from PIL import Image
from rerun.chunk import RrdReader

from crowdsim.cli import main


def test_console_script_is_declared():
    eps = {e.name: e.value for e in entry_points(group="console_scripts")}
    assert eps.get("crowdsim-sim") == "crowdsim.cli:main"


def test_short_run_writes_recording_png_and_summary(tmp_path, capsys):
    rrd, png = tmp_path / "run.rrd", tmp_path / "scene.png"
    rc = main(["--scenario", "hall", "--seconds", "2", "--pedestrians", "4", "--seed", "3",
               "--rerun", str(rrd), "--png", str(png)])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "25 scans (2.00 s simulated, scanner drow, 4 agents)" in out
    assert "scans/s" in out
    for row in ("persons in view", "agents hit by >= 1 beam", "beams on people"):
        assert row in out
    assert "25/25" in err                                   # the tqdm bar went to stderr
    rows = {}
    for ch in RrdReader(rrd).stream():
        rows[ch.entity_path] = rows.get(ch.entity_path, 0) + ch.num_rows
    assert rows["/world/scan"] == 25 and rows["/world/people"] == 25 and rows["/world/map/walls"] == 1
    img = np.asarray(Image.open(png))
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3


def test_other_scanner_and_no_outputs(capsys):
    assert main(["--scenario", "corridor", "--seconds", "0.5", "--scanner", "jrdb_like", "--pedestrians", "1",
                 "--no-progress"]) == 0
    out, err = capsys.readouterr()
    assert "scanner jrdb_like" in out and "rerun recording" not in out and err == ""


@pytest.mark.parametrize("args, message", [
    (["--scenario", "nowhere"], "unknown scenario 'nowhere'"),
    (["--scanner", "nolidar"], "unknown scanner 'nolidar'"),
    (["--scenario", "missing.toml"], "missing.toml"),
    (["--seconds", "-1"], "--seconds"),
    (["--seconds", "nan"], "--seconds"),
    (["--pedestrians", "-2"], "--pedestrians"),
    (["--rerun", "{tmp}/file/run.rrd"], "is a file, not a folder"),
    (["--seconds", "1e15"], "--seconds = 1000000000000000.0: must be <= 86400"),
    (["--pedestrians", "99999"], "--pedestrians = 99999: must be <= 1000"),
])
def test_bad_input_exits_2_with_a_message(args, message, capsys, tmp_path):
    (tmp_path / "file").write_text("x")
    rc = main([a.replace("{tmp}", str(tmp_path)) for a in args] + ["--no-progress"])
    out, err = capsys.readouterr()
    assert rc == 2
    assert message in err and "Traceback" not in err + out


def test_bad_files_name_the_file(tmp_path, capsys):
    bad_scanner = tmp_path / "lidar.toml"
    bad_scanner.write_text("num_beams = 1\n")
    assert main(["--scanner", str(bad_scanner), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "lidar.toml" in err and "num_beams" in err
    bad_scene = tmp_path / "scene.toml"
    bad_scene.write_text("name = 'x'\n[map]\nbounds = [0, 0, 5, 5]\n[robot]\nstart = [9, 9, 0]\n")
    assert main(["--scenario", str(bad_scene), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "scene.toml" in err and "robot.start" in err


def test_argparse_errors_exit_2(capsys):
    assert main(["--seconds", "abc"]) == 2
    err = capsys.readouterr().err
    assert err == "crowdsim-sim: error: argument --seconds: invalid float value: 'abc' (see crowdsim-sim --help)\n"


# --- issue 26: outputs checked before the work, never foreign files, nothing partial ------------------------
SHORT = ["--scenario", "corridor", "--seconds", "0.24", "--pedestrians", "1", "--no-progress"]


def _err_line(capsys, *needles):
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("crowdsim-sim: error: "), err
    for n in needles:
        assert n in lines[0], lines[0]
    return out


def test_outputs_replace_only_earlier_outputs_of_crowdsim_with_force(tmp_path, capsys):
    """Issue 26 class 7: --mcap / --png replaced any existing file. Its own earlier outputs are replaced with
    --force; a user's file never, with or without it."""
    outs = {"--rerun": tmp_path / "r.rrd", "--png": tmp_path / "s.png", "--mcap": tmp_path / "b.mcap"}
    argv = SHORT + [x for o, p in outs.items() for x in (o, str(p))]
    assert main(argv) == 0
    capsys.readouterr()
    for option, path in outs.items():
        assert main(SHORT + [option, str(path)]) == 2
        _err_line(capsys, option, "exists (an earlier output of crowdsim-sim); --force replaces it")
    assert main(argv + ["--force"]) == 0
    capsys.readouterr()
    for option, path in outs.items():
        mine = tmp_path / f"mine{path.suffix}"
        mine.write_bytes(b"\x89PNG\r\n\x1a\n" if path.suffix == ".png" else b"my own data")
        if path.suffix == ".png":                        # a real PNG, but not crowdsim's
            from PIL import Image

            Image.fromarray(np.zeros((2, 2, 3), np.uint8)).save(mine)
        before = mine.read_bytes()
        assert main(SHORT + [option, str(mine), "--force"]) == 2
        _err_line(capsys, option, "was not written by crowdsim-sim", "not even with --force")
        assert mine.read_bytes() == before


def test_output_folders_are_made_alike_and_checked_before_the_banner(tmp_path, capsys):
    """Issue 26 class 8: --mcap /proc/x.mcap failed after the banner; --rerun into a missing folder was refused
    while --mcap made it. Every output's missing folder is made; one that cannot take a file is refused first."""
    for option, name in (("--rerun", "r.rrd"), ("--png", "s.png"), ("--mcap", "b.mcap")):
        path = tmp_path / option.strip("-") / "deeper" / name
        assert main(SHORT + [option, str(path)]) == 0 and path.is_file()
        capsys.readouterr()
        assert main(SHORT + [option, f"/proc/crowdsim-sim-test/{name}"]) == 2
        assert _err_line(capsys, option, "cannot be written") == ""        # before the banner: nothing printed


def test_a_failure_after_the_banner_removes_every_output_and_its_folders(tmp_path, capsys, monkeypatch):
    """Issue 26 class 2: every failure removes what the run started writing (here the image fails last)."""
    import crowdsim.io.render as render

    def broken(*a, **k):
        raise ValueError("the renderer broke")

    monkeypatch.setattr(render, "render_scene", broken)
    argv = SHORT + ["--rerun", str(tmp_path / "a" / "r.rrd"), "--mcap", str(tmp_path / "b" / "x.mcap"),
                    "--png", str(tmp_path / "c" / "s.png")]
    assert main(argv) == 2
    _err_line(capsys, "the renderer broke")
    assert list(tmp_path.iterdir()) == []


def test_ctrl_c_keeps_the_rerun_recording_removes_the_bag_and_prints_one_line(tmp_path, capsys, monkeypatch):
    """Issue 26 class 10: the interrupted message came after a blank line. On Ctrl-C the rerun recording so
    far is closed and kept (as the message says), the partial bag removed."""
    from crowdsim.sim.world import World

    real, calls = World.step, []

    def interrupted(self):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(self)

    monkeypatch.setattr(World, "step", interrupted)
    rrd, bag = tmp_path / "r.rrd", tmp_path / "x.mcap"
    assert main(SHORT + ["--seconds", "2", "--rerun", str(rrd), "--mcap", str(bag)]) == 130
    err = capsys.readouterr().err
    assert err == ("crowdsim-sim: interrupted; the rerun recording so far is closed and readable; a partial --mcap "
                   "is removed\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.rrd"]
    rows = sum(ch.num_rows for ch in RrdReader(rrd).stream() if ch.entity_path == "/world/scan")
    assert rows == 2


def test_a_scenario_too_small_for_pedestrians_names_the_option(capsys):
    """Issue 26 class 10: a huge --pedestrians failed with the preset's words only."""
    assert main(["--scenario", "corridor", "--pedestrians", "100", "--seconds", "0.1", "--no-progress"]) == 2
    _err_line(capsys, "--pedestrians = 100: ", "the preset is full")


def test_a_scanner_too_fast_for_the_seconds_is_bounded_by_scans(tmp_path, capsys):
    """Issue 26 class 5: every size bounded before work, the bound in the message (here the scan count that
    --seconds gives with a scanner of a very short period)."""
    fast = tmp_path / "fast.toml"
    fast.write_text('base = "drow"\nname = "fast"\nmirror_period = 1e-6\nrotations_per_scan = 1\n')
    assert main(["--scanner", str(fast), "--seconds", "10", "--no-progress"]) == 2
    _err_line(capsys, "--seconds = 10: 10,000,000 scans of scanner 'fast'", "must be <= 2,000,000 scans")
    huge = tmp_path / "huge.toml"
    huge.write_text("num_beams = 100000000000\nangle_increment = 1e-12\n")
    assert main(["--scanner", str(huge), "--no-progress"]) == 2
    _err_line(capsys, "huge.toml", "'num_beams' = 100000000000: must be <= 100,000")


def test_a_binary_scenario_file_is_named(tmp_path, capsys):
    """Issue 26 class 10: a binary scenario file failed with the codec's words only."""
    binary = tmp_path / "scene.toml"
    binary.write_bytes(b"name = 'x'\n\x00\xf0\x9f\xff binary")
    assert main(["--scenario", str(binary), "--no-progress"]) == 2
    _err_line(capsys, f"{binary}: not a text scenario file: byte 12 (b'\\xf0') is not UTF-8")


def test_track_runs_a_detector_and_tracker_into_the_bag_and_recording(tmp_path, capsys):
    """--track legs (no network): the bag holds /tracks/markers every scan, the recording tracks/legs, and the scores
    against the exact identities are printed; an unknown detector is one line, exit 2, before any output."""
    import io

    from mcap.reader import make_reader

    bag, rrd = tmp_path / "run.mcap", tmp_path / "run.rrd"
    rc = main(["--scenario", "hall", "--seconds", "1.6", "--pedestrians", "5", "--seed", "2", "--track", "legs",
               "--mcap", str(bag), "--rerun", str(rrd), "--no-progress"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "tracks of legs (Kalman + Hungarian" in out and "HOTA" in out and "ID switches" in out
    topics = [ch.topic for _, ch, _ in make_reader(io.BytesIO(bag.read_bytes())).iter_messages()]
    assert topics.count("/tracks/markers") == topics.count("/scan") == 20
    rows = {}
    for ch in RrdReader(rrd).stream():
        rows[ch.entity_path] = rows.get(ch.entity_path, 0) + ch.num_rows
    assert rows["/tracks/legs"] == 20 and rows["/tracks/legs/velocity"] == 20
    rc = main(["--seconds", "0.5", "--track", "no_such_module:make", "--mcap", str(tmp_path / "x.mcap"),
               "--no-progress"])
    out, err = capsys.readouterr()
    assert rc == 2 and "--track = 'no_such_module:make'" in err and "Traceback" not in err
    assert not (tmp_path / "x.mcap").exists()
