"""Install the CPU build of torch: from PyTorch's CPU wheel index where it is reachable, else the default index.

    python tools/install_torch.py --python .venv/bin/python --index https://download.pytorch.org/whl/cpu \
        --spec torch==2.13.0 [--dry-run]

Why: on PyPI, ``torch`` for Linux is the CUDA build (several GB of NVIDIA libraries); PyTorch's own CPU index
serves the CPU-only wheel. Machines that cannot reach that index (behind a proxy that passes only a PyPI
mirror, or offline with local wheels) fall back to ``pip install <spec>`` from whatever index pip is set up
with. The Makefile calls this with ``TORCH_INDEX`` (empty: use the default index directly).

Reachable means: ``<index>/torch/`` answers an HTTP GET within ``--timeout`` seconds (urllib, so the
usual ``https_proxy`` variables apply). stdlib only: it runs before anything is installed.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import urllib.error
import urllib.request
from typing import Sequence


def reachable(index: str, timeout: float = 10.0) -> tuple[bool, str]:
    """Whether the package index answers for ``torch``, and why not when it does not."""
    if not index:
        return False, "no index given"
    url = index.rstrip("/") + "/torch/"
    try:
        with urllib.request.urlopen(url, timeout=timeout) as r:
            return (200 <= r.status < 300), f"HTTP {r.status}"
    except (urllib.error.URLError, OSError, ValueError) as e:
        return False, str(getattr(e, "reason", e))


def pip_command(python: str, spec: str, index: str | None) -> list[str]:
    """The pip command: ``--index-url`` the CPU index when given, else pip's own configuration."""
    cmd = [python, "-m", "pip", "install", "-q", spec]
    return cmd + ["--index-url", index] if index else cmd


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="tools/install_torch.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--python", default=sys.executable, help="the environment's python (default: this one)")
    p.add_argument("--index", default="https://download.pytorch.org/whl/cpu", help="PyTorch's CPU wheel index")
    p.add_argument("--spec", default="torch==2.13.0", help="the requirement to install")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the index")
    p.add_argument("--dry-run", action="store_true", help="print the pip command instead of running it")
    a = p.parse_args(argv)
    ok, why = reachable(a.index, a.timeout)
    if ok:
        print(f"torch: {a.index} is reachable: installing {a.spec} (CPU build) from it")
    else:
        print(f"torch: {a.index or 'the CPU index'} is not reachable ({why}): installing {a.spec} from the "
              "default index")
    cmd = pip_command(a.python, a.spec, a.index if ok else None)
    if a.dry_run:
        print(" ".join(cmd))
        return 0
    return subprocess.call(cmd)


if __name__ == "__main__":
    sys.exit(main())
