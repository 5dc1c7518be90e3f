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
    (["--rerun", "/no/such/folder/run.rrd"], "does not exist"),
])
def test_bad_input_exits_2_with_a_message(args, message, capsys):
    rc = main(args + ["--no-progress"])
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
