"""The simulated laser: the raycaster, the echo model, surface materials, the scanner model, one sweep's
measurement, and the exact ground truth of every scan and beam (numpy only; no pymunk)."""
