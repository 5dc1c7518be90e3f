"""The command-line helpers of every console script in both packages: one way to parse, check and fail.

* Checks (:func:`check_int`, :func:`check_number`, :func:`parse_int_list`, :func:`check_output_dir`,
  :func:`check_output_file`, :func:`check_input_file`) validate options and every output path *before* the
  work starts, so that a typo never costs a finished run (STYLE.md sections 5 and 6). They raise
  :class:`UsageError` (a ``ValueError``), whose message names the option and the value in the project's form
  ``<option> = <value>: <why>``.
* The output rules every command shares, each in one place: an output is never one of the command's inputs
  nor inside an input data set's folder (:func:`check_not_input`); an existing file is replaced only when
  this command wrote it and ``--force`` is given (:func:`check_replaceable`; :func:`check_new_output_file`
  applies all the rules to one file, :func:`json_written_by` tells a command's own JSON); every failure,
  Ctrl-C included, removes what the run started writing (:class:`Outputs`), and a folder that cannot take
  a file is found before the work (:meth:`Outputs.probe`).
* :class:`ArgumentParser` raises :class:`UsageError` instead of printing the usage and exiting, so that a
  script's ``parse_args`` can be called (and tested) without side effects; :class:`HelpFormatter` shows each
  option's default once: not for required options, flags, or options whose help already says what the
  default is, and not ``(default: None)``.
* :func:`run_main` runs a script's body and turns each expected error into one line on stderr:
  ``<prog>: error: <message>`` with exit status 2 (``ValueError`` and its subclasses: bad options,
  malformed data, unreadable checkpoints; ``OSError``: the file system), and Ctrl-C into
  ``<prog>: interrupted`` with status 130. Anything else is a bug and keeps its traceback.

Nothing here imports torch (but :func:`torch_summary`, on use), pymunk or crowdsim: ``crowdsim`` and
``benchmarks`` use it too.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

__all__ = ["UsageError", "check_int", "check_number", "parse_int_list", "check_output_dir", "check_output_file",
           "check_input_file", "check_not_input", "check_replaceable", "check_new_output_file", "json_written_by",
           "Outputs", "ArgumentParser", "HelpFormatter", "run_main", "error_text", "torch_summary"]


class UsageError(ValueError):
    """A bad command-line option or value (exit status 2); the message names the option and the value."""


def _bad(name: str, value: Any, why: str) -> UsageError:
    return UsageError(f"{name} = {value!r}: {why}")


def check_int(name: str, value: Any, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an ``int`` within ``[lo, hi]`` (either bound may be None); bools are refused.

    Raises:
        UsageError: not an integer, or out of range; the message names ``name`` and the value.
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise _bad(name, value, "must be an integer")
    v = int(value)
    if lo is not None and v < lo:
        raise _bad(name, v, f"must be >= {lo}")
    if hi is not None and v > hi:
        raise _bad(name, v, f"must be <= {hi}")
    return v


def check_number(name: str, value: Any, lo: float | None = None, hi: float | None = None, *,
                 lo_open: bool = False) -> float:
    """``value`` as a finite ``float`` within ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``).

    Raises:
        UsageError: not a number, NaN or infinite, or out of range.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise _bad(name, value, "must be a number")
    v = float(value)
    if not math.isfinite(v):
        raise _bad(name, v, "must be a finite number")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise _bad(name, v, f"must be {'>' if lo_open else '>='} {lo:g}")
    if hi is not None and v > hi:
        raise _bad(name, v, f"must be <= {hi:g}")
    return v


def parse_int_list(name: str, text: str, lo: int | None = None) -> list[int]:
    """``"1,2,3"`` -> ``[1, 2, 3]``: every comma-separated item an integer ``>= lo``; no empty items.

    Raises:
        UsageError: an empty list, an empty item (``"1,,3"``), a non-integer or a value below ``lo``.
    """
    items = str(text).split(",")
    if not str(text).strip() or any(not s.strip() for s in items):
        raise _bad(name, text, "expected comma-separated integers such as 1,2,3 (no empty items)")
    out = []
    for s in items:
        try:
            v = int(s.strip())
        except ValueError:
            raise _bad(name, text, f"{s.strip()!r} is not an integer") from None
        if lo is not None and v < lo:
            raise _bad(name, text, f"every value must be >= {lo}, got {v}")
        out.append(v)
    return out


def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _check_links(name: str, path: Path) -> None:
    """``path`` and the folders above it hold no symbolic link loop and no link to a missing target (both
    would otherwise surface later as a misleading "File exists")."""
    import errno

    for q in (path, *path.parents):
        if os.path.islink(q) and not os.path.exists(q):
            try:
                os.stat(q)
            except OSError as e:
                if e.errno == errno.ELOOP:
                    raise _bad(name, str(path), f"{q} is a symbolic link loop") from None
            raise _bad(name, str(path), f"{q} is a symbolic link to the missing {os.readlink(q)}")


def _check_creatable(name: str, path: Path) -> None:
    """The folders missing above ``path`` can be made: the nearest existing ancestor is a writable folder."""
    anc = _nearest_existing(path.parent if path.parent != path else path)
    if not anc.is_dir():
        raise _bad(name, str(path), f"{anc} is a file, not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise _bad(name, str(path), f"folder {anc} is not writable")


def check_output_dir(name: str, path: str | os.PathLike) -> Path:
    """An output folder: an existing writable folder, or one that can be created (nothing is created).

    Raises:
        UsageError: the path is a file, lies below a file, or its folder is not writable.
    """
    p = Path(path)
    _check_links(name, p)
    if p.exists():
        if not p.is_dir():
            raise _bad(name, str(p), "exists and is not a folder")
        if not os.access(p, os.W_OK | os.X_OK):
            raise _bad(name, str(p), "folder is not writable")
        return p
    _check_creatable(name, p)
    return p


def check_output_file(name: str, path: str | os.PathLike, suffix: str | None = None) -> Path:
    """An output file: not a folder, below a folder that exists or can be created, writable if it exists.

    ``suffix`` (e.g. ``".rrd"``): the file name must end with it.

    Raises:
        UsageError: the path is a folder, lies below a file, cannot be written, or has the wrong suffix.
    """
    p = Path(path)
    if str(path).endswith(os.sep) or p.is_dir():
        raise _bad(name, str(p), "is a folder; give a file name" + (f" ending in {suffix}" if suffix else ""))
    if suffix is not None and not p.name.endswith(suffix):
        raise _bad(name, str(p), f"must be a file name ending in {suffix}")
    _check_links(name, p)
    if p.exists():
        if not p.is_file():
            raise _bad(name, str(p), "exists and is not a regular file")
        if not os.access(p, os.W_OK):
            raise _bad(name, str(p), "exists and is not writable")
        return p
    _check_creatable(name, p)
    return p


def check_input_file(name: str, path: str | os.PathLike) -> Path:
    """An input file that exists and is a regular, readable file.

    Raises:
        UsageError: missing, a folder, or unreadable.
    """
    p = Path(path)
    if not p.exists():
        raise _bad(name, str(p), "no such file")
    if not p.is_file():
        raise _bad(name, str(p), "is not a regular file")
    if not os.access(p, os.R_OK):
        raise _bad(name, str(p), "is not readable")
    return p



def _real(path: str | os.PathLike) -> str:
    return os.path.realpath(os.path.abspath(os.fspath(path)))


def _same_file(a: Path, b: Path) -> bool:
    """``a`` and ``b`` name the same file or folder: resolved (links, ``..``), or the same inode (hard links)."""
    if _real(a) == _real(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _inside(path: Path, folder: Path) -> bool:
    r, f = _real(path), _real(folder)
    return r == f or r.startswith(f.rstrip(os.sep) + os.sep)


def check_not_input(name: str, path: str | os.PathLike, inputs: Sequence[str | os.PathLike] = (), *,
                    folders: Sequence[str | os.PathLike] = ()) -> Path:
    """An output path that is none of the command's ``inputs`` (files or folders it reads) and lies inside
    none of the input data sets' ``folders``, compared resolved (symbolic links, ``..``, ``.``) and, for files
    that exist, by identity (hard links). Nothing is created.

    Raises:
        UsageError: naming the option, the path and the input it would overwrite.
    """
    p = Path(path)
    for q in inputs:
        if _same_file(p, Path(q)):
            raise _bad(name, str(p), f"is the input {q}: an output never replaces one of the command's inputs")
    for f in folders:
        if _inside(p, Path(f)):
            raise _bad(name, str(p), f"lies inside the input data set folder {f}: write the output elsewhere")
    return p


def _is_ours(ours: Callable[[Path], bool], p: Path) -> bool:
    try:
        return bool(ours(p))
    except Exception:  # noqa: BLE001 - a file the probe cannot read is not this command's
        return False


def check_replaceable(name: str, path: str | os.PathLike, *, force: bool = False,
                      ours: Callable[[Path], bool] | None = None, prog: str | None = None) -> Path:
    """An output path that may be written: it does not exist, or it is an earlier output of this command
    (``ours(path)`` is true; without ``ours`` any regular file counts) and ``force`` is given.

    Raises:
        UsageError: it exists and this command did not write it (never replaced, even with ``--force``), or
            it is this command's and ``--force`` is missing.
    """
    p = Path(path)
    if not os.path.lexists(p):
        return p
    who = prog or "this command"
    if not p.is_file() or (ours is not None and not _is_ours(ours, p)):
        raise _bad(name, str(p), f"exists and was not written by {who}: it is never replaced (not even with "
                                 "--force); choose another name")
    if not force:
        raise _bad(name, str(p), f"exists (an earlier output of {who}); --force replaces it")
    return p


def check_new_output_file(name: str, path: str | os.PathLike, *, suffix: str | None = None,
                          inputs: Sequence[str | os.PathLike] = (), folders: Sequence[str | os.PathLike] = (),
                          force: bool = False, ours: Callable[[Path], bool] | None = None,
                          prog: str | None = None) -> Path:
    """Every rule for one output file, before the work: :func:`check_output_file`, :func:`check_not_input`
    and :func:`check_replaceable`, in that order. Nothing is created.

    Raises:
        UsageError: naming the option, the path and the rule.
    """
    p = check_output_file(name, path, suffix=suffix)
    check_not_input(name, p, inputs, folders=folders)
    return check_replaceable(name, p, force=force, ours=ours, prog=prog)


def json_written_by(prog: str, *, max_bytes: int = 64 << 20) -> Callable[[Path], bool]:
    """An ``ours`` probe for :func:`check_replaceable`: a JSON object whose ``"format"`` starts with
    ``"<prog>/"`` (how every command of the project marks its JSON); larger files than ``max_bytes`` are not."""
    import json

    def ours(p: Path) -> bool:
        if p.stat().st_size > max_bytes:
            return False
        obj = json.loads(p.read_text(encoding="utf-8"))
        return isinstance(obj, dict) and str(obj.get("format", "")).startswith(f"{prog}/")

    return ours


class Outputs:
    """What one run of a command writes, so that a failure removes it: every failure (an error, Ctrl-C)
    leaves the file system as the run found it, but for files it replaced with ``--force`` (written
    atomically, so either the old or the complete new one).

    ::

        with Outputs() as made:
            made.probe("--json", path)          # before the work: the folder takes a file (made if missing)
            ...                                 # the work
            write_json_atomic(made.add(path), result)

    :meth:`folder_for` and :meth:`probe` make the missing folders above a path; :meth:`add` records a file the
    run writes. Leaving the block by an exception removes, newest first, every recorded file that did not
    exist when it was recorded and every folder the run made that is empty again; a normal exit keeps all.
    """

    def __init__(self) -> None:
        self._files: list[Path] = []
        self._folders: list[Path] = []

    def folder_for(self, path: str | os.PathLike) -> Path:
        """Make the missing folders above ``path`` (recorded); returns ``path``."""
        p = Path(path)
        missing = []
        q = p.parent
        while not q.exists() and q != q.parent:
            missing.append(q)
            q = q.parent
        for q in reversed(missing):
            q.mkdir()
            self._folders.append(q)
        return p

    def folder(self, path: str | os.PathLike) -> Path:
        """Make the folder ``path`` and those above it where missing (recorded); returns ``path``."""
        p = Path(path)
        self.folder_for(p / "x")
        return p

    def add(self, path: str | os.PathLike) -> Path:
        """Record a file this run writes (removed on failure unless it existed before); returns ``path``."""
        p = Path(path)
        if not os.path.lexists(p):
            self._files.append(p)
        return p

    def keep(self, path: str | os.PathLike) -> None:
        """Keep ``path`` even on failure (what an interrupted run leaves on purpose, e.g. a closed recording)."""
        self._files = [f for f in self._files if f != Path(path)]

    def probe(self, name: str, path: str | os.PathLike) -> Path:
        """Make the folders above ``path`` and create and delete a hidden file there: a folder that cannot
        take the output (read-only, ``/proc``, a full disk's metadata) is found before the work.

        Raises:
            UsageError: naming the option and the path, with the system's reason.
        """
        import uuid

        p = Path(path)
        try:
            self.folder_for(p)
            tmp = p.with_name(f".{p.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.probe")
            with open(tmp, "xb"):
                pass
            tmp.unlink()
        except OSError as e:
            raise _bad(name, str(p), f"cannot be written: {e.strerror or e}") from None
        return p

    def remove(self) -> None:
        """Remove what was recorded (what a failure does)."""
        for f in reversed(self._files):
            try:
                f.unlink()
            except FileNotFoundError:
                pass
        for d in reversed(self._folders):
            try:
                d.rmdir()
            except OSError:
                pass
        self._files.clear()
        self._folders.clear()

    def __enter__(self) -> "Outputs":
        return self

    def __exit__(self, exc_type: Any, *exc: Any) -> None:
        if exc_type is not None:
            self.remove()


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the description's layout and appends ``(default: X)`` where that tells the reader something."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        # identity, not ==: a default of 0 or 1 is worth showing, False and True (flags) are not
        if ("default" in text.lower() or action.required or not action.option_strings
                or any(d is x for x in (None, False, True, argparse.SUPPRESS)) or d == []):
            return text
        return f"{text} (default: %(default)s)"


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` that raises :class:`UsageError` (one line, exit 2 via :func:`run_main`)."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # noqa: D401 - argparse's hook
        raise UsageError(f"{message} (see {self.prog} --help)")


def error_text(prog: str, e: BaseException) -> str:
    """The one-line message of an expected error, without a repeated ``<prog>:`` prefix."""
    if isinstance(e, OSError) and not isinstance(e, UsageError) and e.strerror:
        where = f"{e.filename}: " if e.filename else ""
        msg = f"{where}{e.strerror}"
    else:
        msg = str(e) or type(e).__name__
    msg = " ".join(line.strip() for line in msg.splitlines() if line.strip())
    for prefix in (f"{prog}: error: ", f"{prog}: "):
        if msg.startswith(prefix):
            msg = msg[len(prefix):]
    return msg


def run_main(prog: str, body: Callable[[Sequence[str] | None], int | None], argv: Sequence[str] | None = None, *,
             interrupted: str = "") -> int:
    """Run ``body(argv)`` and return its exit status; expected errors become one line on stderr.

    Args:
        prog: the console script's name, the prefix of every line.
        body: the script; returns its status (None: 0).
        argv: the arguments (None: ``sys.argv[1:]``).
        interrupted: what Ctrl-C leaves behind, appended to the ``interrupted`` line (e.g. what is kept).

    Returns:
        ``body``'s status, 2 for an expected error, 130 for Ctrl-C.
    """
    try:
        rc = body(argv)
    except BrokenPipeError:               # the reader went away (``| head``): not an error of ours
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())   # so that the interpreter's final flush stays quiet
        return 1
    except KeyboardInterrupt:
        # no blank line first: a progress bar ends its own line when it closes
        print(f"{prog}: interrupted" + (f"; {interrupted}" if interrupted else ""), file=sys.stderr)
        return 130
    except (ValueError, OSError) as e:
        print(f"{prog}: error: {error_text(prog, e)}", file=sys.stderr)
        return 2
    return 0 if rc is None else int(rc)


def torch_summary(device) -> str:
    """``"cpu, 2 torch threads"`` (or the CUDA device's name): what the header line of a torch script says."""
    import torch

    dev = torch.device(device)
    if dev.type == "cuda":
        return f"{dev} ({torch.cuda.get_device_name(dev)})"
    return f"{dev.type}, {torch.get_num_threads()} torch thread{'s' if torch.get_num_threads() != 1 else ''}"
