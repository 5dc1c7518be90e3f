"""Is a DROW-format data set complete and intact? The metadata ``crowdsim-generate`` leaves in its folder.

A data set made by ``crowdsim-generate`` (:mod:`crowdsim.generate`) holds, next to its splits:

* while it is being made, the plan :data:`PLAN_FILE` (the configuration and the names of the recordings
  it will write); an interrupted run leaves it behind, and running the same command again finishes it;
* once finished, :data:`MANIFEST_FILE` (``manifest.json``), which lists every recording with the
  SHA-256 of each of its files (``"files": {"csv": ..., "wp": ..., "labels.npz": ...}``).

:func:`check_dataset` is what the readers call before they start (``crowdsim-train``, ``crowdsim-eval``,
``crowdsim-bench``): a plan without a manifest, a recording of the manifest with a missing file, or a
file whose checksum differs is refused with :class:`DatasetError`, naming what is missing and how to
rebuild it. So is a manifest that cannot vouch for its folder (:func:`manifest_problem`): a recording in a
split folder it does not list, a ``manifest.json`` of another format, one whose recordings have no
checksums, or one that matches none of the recordings it lists (another data set's manifest). A folder
with neither file (the real DROW data, or your own) is read as it is.

stdlib only: the simulator (``crowdsim.generate`` writes these files) and the detector both use it.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

__all__ = ["MANIFEST_FILE", "PLAN_FILE", "MANIFEST_PREFIX", "DatasetError", "Problem", "sha256_file",
           "recording_files", "recording_checksums", "read_metadata", "dataset_problems", "check_dataset",
           "unlisted_recordings", "manifest_problem"]

MANIFEST_FILE = "manifest.json"
PLAN_FILE = ".crowdsim-generate.json"     # the plan of a run in progress (removed when it completes)
MANIFEST_PREFIX = "crowdsim-generate/"    # the "format" of both files starts with it
_CHUNK = 1 << 20


class DatasetError(ValueError):
    """A data set that must not be used as it is: unfinished, a file missing or altered, unreadable metadata."""


@dataclass(frozen=True)
class Problem:
    """What is wrong with one recording: ``split/name`` and why (a file missing, or not what was written)."""

    split: str
    name: str
    why: str

    def __str__(self) -> str:
        return f"{self.split}/{self.name}: {self.why}"


def sha256_file(path: str | os.PathLike) -> str:
    """The hex SHA-256 of a file's bytes, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(_CHUNK), b""):
            h.update(block)
    return h.hexdigest()


def recording_files(split_dir: str | os.PathLike, name: str) -> dict[str, Path]:
    """Every file of recording ``name`` in a split folder, by suffix: ``<name>.bag.<suffix>``.

    Hidden temporaries of an interrupted writer (``.<name>.bag.<suffix>.<pid>.<tag>.tmp``) are not files of it.
    """
    d = Path(split_dir)
    stem = f"{name}.bag."
    if not d.is_dir():
        return {}
    return {p.name[len(stem):]: p for p in sorted(d.iterdir())
            if p.name.startswith(stem) and p.is_file() and len(p.name) > len(stem)}


def recording_checksums(split_dir: str | os.PathLike, name: str) -> dict[str, str]:
    """``{suffix: sha256}`` of every file of a recording (what the manifest stores under ``"files"``)."""
    return {s: sha256_file(p) for s, p in recording_files(split_dir, name).items()}


def _read_json(path: Path, what: str) -> dict[str, Any]:
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise DatasetError(f"{path}: the data set's {what} cannot be read ({type(e).__name__}: {e})") from None
    if not isinstance(obj, dict):
        raise DatasetError(f"{path}: the data set's {what} is not a JSON object")
    return obj


def read_metadata(root: str | os.PathLike) -> tuple[str, dict[str, Any]] | None:
    """``("manifest", manifest)``, ``("plan", plan)`` or None (no crowdsim-generate metadata in ``root``).

    Raises:
        DatasetError: the file is there but unreadable or not JSON.
    """
    root = Path(root)
    for kind, name in (("manifest", MANIFEST_FILE), ("plan", PLAN_FILE)):
        p = root / name
        if p.is_file():
            obj = _read_json(p, kind)
            if str(obj.get("format", "")).startswith(MANIFEST_PREFIX):
                return kind, obj
            if kind == "plan":
                raise DatasetError(f"{p}: not a crowdsim-generate plan (format {obj.get('format')!r})")
    return None


def _entries(meta: dict[str, Any], path: Path) -> list[dict[str, Any]]:
    recs = meta.get("recordings")
    if not isinstance(recs, list) or not all(isinstance(r, dict) and isinstance(r.get("name"), str)
                                             and isinstance(r.get("split"), str) for r in recs):
        raise DatasetError(f"{path}: its 'recordings' list is missing or malformed")
    return recs


def _recording_problem(root: Path, entry: dict[str, Any]) -> str | None:
    split_dir = root / entry["split"]
    files = recording_files(split_dir, entry["name"])
    want = entry.get("files")
    if not isinstance(want, dict):          # a manifest without checksums (written before they existed)
        return None if "csv" in files else "its .csv is missing"
    missing = sorted(s for s in want if s not in files)
    if missing:
        return f"{', '.join('.bag.' + s for s in missing)} missing"
    for suffix, digest in sorted(want.items()):
        if sha256_file(files[suffix]) != digest:
            return f".bag.{suffix} differs from what was written (its SHA-256 does not match the manifest's)"
    return None


def dataset_problems(root: str | os.PathLike, splits: Iterable[str] | None = None) -> list[Problem]:
    """Every recording of ``root``'s manifest (in ``splits``, default all) that is missing or altered.

    Returns [] for a folder without metadata (nothing to check against).

    Raises:
        DatasetError: unreadable metadata, or an unfinished run (a plan and no manifest).
    """
    root = Path(root)
    meta = read_metadata(root)
    if meta is None:
        return []
    kind, obj = meta
    if kind == "plan":
        raise _unfinished(root, obj, splits)
    keep = None if splits is None else set(splits)
    return [Problem(e["split"], e["name"], why) for e in _entries(obj, root / MANIFEST_FILE)
            if (keep is None or e["split"] in keep) and (why := _recording_problem(root, e)) is not None]


def unlisted_recordings(root: str | os.PathLike, splits: Iterable[str] | None = None) -> list[tuple[str, str]]:
    """``(split, name)`` of every recording (``<name>.bag.csv``) in ``root``'s split folders that its manifest does
    not list; [] for a folder without a manifest (nothing to check against)."""
    from detector.data.drow import SPLITS, list_recordings

    root = Path(root)
    meta = read_metadata(root)
    if meta is None or meta[0] != "manifest":
        return []
    listed = {(e["split"], e["name"]) for e in _entries(meta[1], root / MANIFEST_FILE)}
    out = []
    for split in (SPLITS if splits is None else splits):
        if (root / split).is_dir():
            out += [(split, n) for n in (q.name[: -len(".bag.csv")] for q in list_recordings(root / split))
                    if (split, n) not in listed]
    return out


def manifest_problem(root: str | os.PathLike, splits: Iterable[str]) -> str | None:
    """Why ``root``'s ``manifest.json`` cannot vouch for the recordings of ``splits`` (None: it can, or there is
    none): it is not a crowdsim-generate manifest (another format: the folder would otherwise be read as plain
    DROW data, unchecked), or a recording of those splits that it lists has no checksums (``"files"``), so its
    files cannot be told from another data set's. The message names the file."""
    root = Path(root)
    path = root / MANIFEST_FILE
    if not path.is_file():
        return None
    obj = _read_json(path, "manifest")
    fmt = obj.get("format")
    if not str(fmt).startswith(MANIFEST_PREFIX):
        return (f"{path}: not a crowdsim-generate manifest (format {fmt!r}), so the recordings in {root} cannot "
                f"be checked against it; move it out of the folder to read it as a plain DROW data set")
    keep = set(splits)
    bare = [e for e in _entries(obj, path) if e["split"] in keep and not isinstance(e.get("files"), dict)]
    if bare:
        return (f"{path}: lists {bare[0]['split']}/{bare[0]['name']}"
                + (f" and {len(bare) - 1} more recording(s)" if len(bare) > 1 else "")
                + " without checksums ('files'), so it cannot tell this folder's recordings from another data "
                  "set's (an older crowdsim-generate wrote it, or it was edited); run the crowdsim-generate "
                  "command that made the data set again: it writes them")
    return None


def _unfinished(root: Path, plan: dict[str, Any], splits: Iterable[str] | None) -> DatasetError:
    keep = None if splits is None else set(splits)
    where = "" if keep is None else f" of the {' and '.join(sorted(keep))} split{'s' if len(keep) > 1 else ''}"
    try:
        planned = [e for e in _entries(plan, root / PLAN_FILE) if keep is None or e["split"] in keep]
    except DatasetError:
        planned = None
    if planned is None:
        what = "its recordings are not all written"
    else:
        missing = [e["name"] for e in planned if "csv" not in recording_files(root / e["split"], e["name"])]
        what = (f"{len(missing)} of {len(planned)} planned recordings{where} are missing"
                + (f" ({', '.join(missing[:5])}{', ...' if len(missing) > 5 else ''})" if missing else ""))
    return DatasetError(f"{root}: an unfinished crowdsim-generate run ({PLAN_FILE} is there, {MANIFEST_FILE} is "
                        f"not): {what}; run the same crowdsim-generate command again to finish it")


def check_dataset(root: str | os.PathLike, splits: Iterable[str]) -> None:
    """Refuse to read ``splits`` of a generated data set that is unfinished, incomplete or altered, that holds
    a recording its manifest does not list, or whose manifest cannot vouch for it (:func:`manifest_problem`;
    another data set's manifest matches none of the recordings it lists).

    A folder without crowdsim-generate metadata (e.g. the real DROW data) passes unchecked.

    Raises:
        DatasetError: naming the recordings and files, and how to rebuild them.
    """
    splits = list(splits)
    why = manifest_problem(root, splits)
    if why is not None:
        raise DatasetError(why)
    extra = unlisted_recordings(root, splits)
    if extra:
        raise DatasetError(f"{root}: {extra[0][0]}/{extra[0][1]}.bag.csv"
                           + (f" and {len(extra) - 1} more recording(s) are" if len(extra) > 1 else " is")
                           + f" not listed in its {MANIFEST_FILE} (crowdsim-generate did not write it there): move it "
                           "out, or generate a data set that holds it; only what the manifest lists is read")
    root = Path(root)
    problems = dataset_problems(root, splits)
    if problems:
        shown = "; ".join(map(str, problems[:3])) + (f"; ... ({len(problems)} in all)" if len(problems) > 3 else "")
        keep = set(splits)
        listed = sum(e["split"] in keep for e in _entries(read_metadata(root)[1], root / MANIFEST_FILE))
        if len(problems) == listed > 1 and all("differs" in p.why for p in problems):
            # nothing the manifest lists is what it says: most likely not this folder's manifest
            raise DatasetError(f"{root / MANIFEST_FILE}: matches none of the {listed} recordings it lists in the "
                               f"{' and '.join(sorted(keep))} split(s) (every one's SHA-256 differs, e.g. "
                               f"{problems[0]}): it is another data set's manifest, or every recording was altered; "
                               "put the data set's own manifest back, or generate the data set again")
        raise DatasetError(f"{root}: {len(problems)} recording(s) are missing or damaged ({shown}) against "
                           f"{root / MANIFEST_FILE}; run the crowdsim-generate command that made the data set again: "
                           "it re-simulates them")
