"""Named scenes: the crowd presets, the care-facility presets, the shipped example files, and the one resolver
of a scenario name, file or object."""
