"""crowdsim.scenes.care: the care-home presets (care_aisle, care_dayroom, care_junction), built through
make_scenario. Oracle: what DROW's recordings show, as bounds over 12 seeds of each preset: about as many
walking-aid users as walking people, a few pedestrians, and in half the seeds or more a robot that stands, glass
and a map that reaches beyond the scanner's 30 m."""
import numpy as np

from crowdsim.scenes.presets import make_scenario


def test_care_presets_look_like_drow():
    """DROW's scenes: under one pedestrian and about one wheelchair or walker user per scan, a robot that
    mostly stands; corridors that run beyond the scanner's 30 m and glass."""
    from crowdsim.sensor.ground_truth import AgentClass
    for name in ("care_aisle", "care_dayroom", "care_junction"):
        classes, parked, glass, far = [], 0, 0, 0
        for seed in range(12):
            s = make_scenario(name, seed)
            classes += [p.agent_class for p in s.pedestrians]
            parked += s.robot.controller == "parked" or s.robot.dwell > 0
            m = s.map.build(dict((mm.name, mm) for mm in s.materials))
            glass += len(m.glass_segments[0]) > 0
            lo, hi = np.asarray(m.bounds[:2]), np.asarray(m.bounds[2:])
            far += float(np.hypot(*(hi - lo))) > 30.0
        aid = sum(c != AgentClass.PERSON for c in classes)
        assert 0.6 <= aid / (len(classes) - aid) <= 1.6, name           # about as many aid users as walkers
        assert len(classes) / 12 <= 6, name
        assert glass >= 6 and far >= 6 and parked >= 6, name
