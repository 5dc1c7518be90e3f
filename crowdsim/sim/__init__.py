"""The physical world: maps, the crowd's social force, the two-legged gait, the robot, scenarios and where
agents spawn, and the pymunk World that steps them and sweeps the scanner."""
