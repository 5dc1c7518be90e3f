"""Where the tests' data lie, for test modules at any depth of the mirrored layout."""
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]
REPO = TESTS.parent
GOLDEN = TESTS / "golden"
