"""Issue 26: the output rules every command shares (``detector.cli``), as properties.

* an output is never one of the command's inputs, whatever the path's spelling (``.``, ``..``, doubled
  slashes, a symbolic link to it or to a folder above it, a hard link), nor inside an input data set folder;
* an existing file is replaced only when the command wrote it and ``--force`` is given;
* :class:`~detector.cli.Outputs` leaves the tree as it found it after any failure, and keeps everything
  after a success;
* the checks never write; Ctrl-C is one line, with no blank line before it.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from detector.cli import (Outputs, UsageError, check_new_output_file, check_not_input, check_replaceable,
                          json_written_by, run_main)

FUNC_SCOPED = [HealthCheck.function_scoped_fixture]
NAMES = st.sampled_from(["a", "b", "rec.bag.csv", "x.json"])


def _tree(root: Path) -> dict[str, bytes | None]:
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() and not p.is_symlink() else None)
            for p in root.rglob("*")}


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """An input data set ``data/train/rec.bag.csv`` (+ .odom2), a link to its folder and to its file, a hard link,
    and an output area ``out``."""
    root = tmp_path_factory.mktemp("paths")
    (root / "data" / "train").mkdir(parents=True)
    (root / "data" / "train" / "rec.bag.csv").write_text("0,0.0,1,2\n")
    (root / "data" / "train" / "rec.bag.odom2").write_text("0,0.0,0,0,0\n")
    (root / "out").mkdir()
    (root / "dirlink").symlink_to(root / "data" / "train")
    (root / "filelink.json").symlink_to(root / "data" / "train" / "rec.bag.csv")
    os.link(root / "data" / "train" / "rec.bag.odom2", root / "hard.json")
    return root


def _spellings(root: Path, rel: str):
    """Ways to write the path ``root/rel``: as it is, with ``.`` and ``..`` and doubled slashes, through the
    folder link, relative to the working folder."""
    parts = rel.split("/")
    return st.sampled_from([
        str(root / rel),
        str(root) + "/./" + rel,
        str(root) + "//" + "//".join(parts),
        str(root / "out" / ".." / rel),
        str(root / parts[0] / ".." / rel),
        *([str(root / "dirlink" / parts[-1])] if rel.startswith("data/train/") else []),
        os.path.relpath(root / rel),
    ])


@given(data=st.data(), target=st.sampled_from(["data/train/rec.bag.csv", "data/train/rec.bag.odom2"]))
@settings(suppress_health_check=FUNC_SCOPED)
def test_an_output_spelled_any_way_is_never_an_input(world, data, target):
    inputs = [world / "data" / "train" / "rec.bag.csv", world / "data" / "train" / "rec.bag.odom2"]
    path = data.draw(_spellings(world, target))
    before = _tree(world)
    with pytest.raises(UsageError, match="is the input"):
        check_not_input("--json", path, inputs)
    with pytest.raises(UsageError, match="is the input|inside the input data set folder"):
        check_new_output_file("--json", path, inputs=inputs, folders=[world / "data"], force=True)
    assert _tree(world) == before


@pytest.mark.parametrize("link", ["filelink.json", "hard.json"])
def test_links_to_an_input_are_the_input(world, link):
    inputs = [world / "data" / "train" / "rec.bag.csv", world / "data" / "train" / "rec.bag.odom2"]
    with pytest.raises(UsageError, match="is the input"):
        check_not_input("--json", world / link, inputs)


@given(data=st.data(), name=NAMES, depth=st.integers(0, 2))
@settings(suppress_health_check=FUNC_SCOPED)
def test_nothing_is_written_inside_an_input_folder(world, data, name, depth):
    rel = "/".join(["data", "train", "sub", "deeper"][: 1 + depth] + [name])
    path = data.draw(_spellings(world, rel))
    with pytest.raises(UsageError, match="inside the input data set folder"):
        check_not_input("--json", path, folders=[world / "data"])


@given(name=NAMES, sub=st.sampled_from(["", "new/", "new/deeper/"]))
@settings(suppress_health_check=FUNC_SCOPED)
def test_outputs_elsewhere_pass_and_nothing_is_written(world, name, sub):
    inputs = [world / "data" / "train" / "rec.bag.csv"]
    path = world / "out" / f"{sub}{name}"
    before = _tree(world)
    assert check_new_output_file("--json", path, inputs=inputs, folders=[world / "data"]) == path
    assert _tree(world) == before
    # a sibling whose name starts like the input folder's is not inside it
    assert check_not_input("--json", world / "data2" / name, folders=[world / "data"]) == world / "data2" / name


@given(exists=st.booleans(), ours=st.booleans(), force=st.booleans())
@settings(suppress_health_check=FUNC_SCOPED)
def test_an_existing_file_is_replaced_only_when_ours_and_forced(tmp_path_factory, exists, ours, force):
    d = tmp_path_factory.mktemp("repl")
    p = d / "results.json"
    if exists:
        p.write_text('{"format": "crowdsim-stats/1"}' if ours else '{"format": "my-own/1"}')
    before = _tree(d)
    allowed = not exists or (ours and force)
    try:
        check_replaceable("--json", p, force=force, ours=json_written_by("crowdsim-stats"), prog="crowdsim-stats")
        assert allowed
    except UsageError as e:
        assert not allowed
        assert ("--force replaces it" in str(e)) == ours         # said only where --force would help
    assert _tree(d) == before


def test_a_probe_that_fails_counts_as_not_ours(tmp_path):
    p = tmp_path / "x.json"
    p.write_bytes(b"\xff\xfe not json")
    with pytest.raises(UsageError, match="not written by"):
        check_replaceable("--json", p, force=True, ours=json_written_by("crowdsim-stats"))
    (tmp_path / "d.json").mkdir()
    with pytest.raises(UsageError, match="not written by"):
        check_replaceable("--json", tmp_path / "d.json", force=True)


# --- Outputs: every failure leaves the tree as it was ------------------------------------------------------
OPS = st.lists(st.tuples(st.sampled_from(["folder", "file", "existing", "probe"]),
                         st.lists(st.sampled_from(["a", "b", "c"]), min_size=1, max_size=3)), max_size=6)


@given(ops=OPS, fail=st.sampled_from([None, ValueError, KeyboardInterrupt]))
@settings(suppress_health_check=FUNC_SCOPED)
def test_outputs_undo_everything_on_failure_and_keep_everything_on_success(tmp_path_factory, ops, fail):
    root = tmp_path_factory.mktemp("outs")
    (root / "existing.txt").write_text("keep me")
    before = _tree(root)
    written = set()
    try:
        with Outputs() as made:
            for kind, parts in ops:
                path = root.joinpath(*parts)
                if path.exists() and path.is_file():
                    continue
                if kind == "folder":
                    if not any(p.is_file() for p in [path, *path.parents]):
                        made.folder(path)
                elif kind == "probe":
                    try:
                        made.probe("--x", path / "f.txt")
                    except UsageError:
                        pass
                elif not (path.is_dir() or any(p.is_file() for p in path.parents)):
                    target = root / "existing.txt" if kind == "existing" else path
                    made.folder_for(target)
                    made.add(target).write_text("new")
                    written.add(target)
            if fail is not None:
                raise fail("stop")
    except (ValueError, KeyboardInterrupt):
        pass
    after = _tree(root)
    if fail is None:
        assert all(p.is_file() for p in written)
    else:   # the tree as it was, but for a file that existed before (replaced: what --force means)
        expected = dict(before)
        if root / "existing.txt" in written:
            expected["existing.txt"] = b"new"
        assert after == expected


# --- Ctrl-C -------------------------------------------------------------------------------------------------
def test_ctrl_c_is_one_line_without_a_blank_line_before_it(capsys):
    def body(argv):
        raise KeyboardInterrupt

    assert run_main("crowdsim-x", body, [], interrupted="nothing was written") == 130
    assert capsys.readouterr().err == "crowdsim-x: interrupted; nothing was written\n"
