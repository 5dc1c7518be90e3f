"""One way to fail, for every console script: argument parsing, ``--help`` text and error reporting.

* :class:`ArgumentParser` raises :class:`~detector._checks.UsageError` instead of printing the usage and
  exiting, so that a script's ``parse_args`` can be called (and tested) without side effects.
* :class:`HelpFormatter` shows each option's default once: not for required options, flags, or options
  whose help already says what the default is, and not ``(default: None)``.
* :func:`run_main` runs a script's body and turns each expected error into one line on stderr:
  ``<prog>: error: <message>`` with exit status 2 (``ValueError`` and its subclasses: bad options,
  malformed data, unreadable checkpoints; ``OSError``: the file system), and Ctrl-C into
  ``<prog>: interrupted`` with status 130. Anything else is a bug and keeps its traceback.

torch is imported only by :func:`torch_summary`, on use.
"""
from __future__ import annotations

import argparse
import sys
from typing import Callable, Sequence

from detector._checks import UsageError

__all__ = ["ArgumentParser", "HelpFormatter", "run_main", "error_text", "torch_summary"]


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
        print(f"\n{prog}: interrupted" + (f"; {interrupted}" if interrupted else ""), file=sys.stderr)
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
