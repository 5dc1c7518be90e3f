"""crowdsim.scenes.presets: the preset names and make_scenario. Oracles: the same seed gives the same scenario
and another seed another one; every start clear of the walls (the built map's wall distances) and of the other
pedestrians (their pairwise distances against the sums of their radii); the aisle's classes and standing people
counted; an unknown name refused naming it."""
import numpy as np
import pytest

from crowdsim.scenes.presets import SCENARIO_PRESETS, make_scenario
from detector.data.labels import AgentClass


def test_presets_are_the_six_crowds_and_the_care_family():
    assert SCENARIO_PRESETS == ("empty", "corridor", "hall", "crossing", "doorway", "aisle", "care_aisle",
                                "care_dayroom", "care_junction")


@pytest.mark.parametrize("name", SCENARIO_PRESETS)
def test_presets_build_and_vary_with_the_seed(name):
    a, b, c = make_scenario(name, seed=1), make_scenario(name, seed=1), make_scenario(name, seed=2)
    assert a == b
    assert a != c
    assert a.name == name and a.pedestrians
    m = a.build_map()
    starts = np.array([p.start for p in a.pedestrians])
    radii = np.array([p.collider_radius for p in a.pedestrians])
    assert np.all(m.distance_to_walls(starts) >= radii)
    d = np.hypot(*(starts[:, None] - starts[None]).transpose(2, 0, 1)) + np.eye(len(starts)) * 9
    assert np.all(d >= radii[:, None] + radii[None])
    assert len(make_scenario(name, seed=3, num_pedestrians=5).pedestrians) == 5


def test_aisle_has_every_class_and_standing_people():
    s = make_scenario("aisle", seed=0, num_pedestrians=20)
    classes = {p.agent_class for p in s.pedestrians}
    assert classes == {AgentClass.PERSON, AgentClass.WALKER, AgentClass.WHEELCHAIR}
    assert any(p.standing for p in s.pedestrians)
    walking_people = [p.speed for p in s.pedestrians if p.agent_class == AgentClass.PERSON and not p.standing]
    assert max(walking_people) <= 1.3          # slow walkers


def test_unknown_preset():
    with pytest.raises(ValueError, match="unknown scenario preset 'mall'"):
        make_scenario("mall")
