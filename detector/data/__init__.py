"""Data on disk: the DROW format (scans, annotations, odometry), the label sidecar, training samples, data-set
manifests and atomic JSON results (numpy only)."""
