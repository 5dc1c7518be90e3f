"""Small simulated data sets for the bench's and eval's tests: a ``crowdsim-generate`` test split with every scan
annotated, as the bench's suites are made."""
from __future__ import annotations

from pathlib import Path


def simulated_folder(root: Path, recordings: int, scans: int, seed: int, density: tuple[float, float] | None = None,
                     **config) -> Path:
    """``root`` filled with ``recordings`` recordings of ``scans`` scans (test split, every scan annotated, the
    generator's care scenes; ``density`` scales the crowds, ``config`` sets other GenerateConfig fields)."""
    from crowdsim.generate import GenerateConfig, Randomisation, generate

    if density is not None:
        config["randomisation"] = Randomisation(density=density)
    generate(root, GenerateConfig(recordings=recordings, scans=scans, split=(0.0, 0.0, 1.0), annotate="all",
                                  seed=seed, **config), workers=1, progress=False, say=lambda m: None)
    return root
