"""Moved: ``python -m detector.checkpoint export`` is now ``python -m detector.runtime.export`` (this says so)."""
import sys

if __name__ == "__main__":
    print("python -m detector.checkpoint: moved; run python -m detector.runtime.export SRC DST [--onnx ...]",
          file=sys.stderr)
    raise SystemExit(2)
raise ImportError("detector.checkpoint moved: use detector.runtime.checkpoint (loading) or detector.runtime.export")
