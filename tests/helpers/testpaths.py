"""Where the tests' data lie, for test modules at any depth of the mirrored layout."""
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]
REPO = TESTS.parent
GOLDEN = TESTS / "golden"


def golden_arrays(name: str) -> dict:
    """Every array of the golden file ``name`` (``golden_io.npz``: the published implementation's fixed inputs and
    outputs; ``golden_eval.npz``: its evaluation), loaded whole."""
    import numpy as np

    with np.load(GOLDEN / name) as z:
        return {k: z[k] for k in z.files}
