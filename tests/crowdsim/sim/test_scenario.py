"""crowdsim.sim.scenario: scenario files (round trip) and validation errors that name the file and the field; the
presets themselves: tests/crowdsim/scenes/test_presets.py and test_care.py."""
import json
import math

import numpy as np
import pytest

from detector.data.labels import AgentClass
from crowdsim.scenes.presets import make_scenario
from crowdsim.sim.scenario import (MapSpec, PedestrianSpec, RobotSpec, Scenario, load_scenario, save_scenario, scenario_from_dict, to_toml)
from testpaths import REPO

EXAMPLES = REPO / "crowdsim" / "scenes" / "scenarios"
EXAMPLE_FILES = sorted(EXAMPLES.glob("*.toml"))


@pytest.mark.parametrize("path", EXAMPLE_FILES, ids=lambda p: p.name)
def test_example_files_round_trip(path, tmp_path):
    assert len(EXAMPLE_FILES) >= 2
    s = load_scenario(path)
    assert s.source == str(path) and s.pedestrians
    for suffix in (".toml", ".json"):
        out = tmp_path / f"copy{suffix}"
        save_scenario(s, out)
        back = load_scenario(out)
        assert back == s
        assert back.to_dict() == s.to_dict()
    # the file form reproduces the file's content
    raw = load_scenario(path).to_dict()
    assert scenario_from_dict(json.loads(json.dumps(raw))) == s


def test_preset_round_trips_through_toml(tmp_path):
    s = make_scenario("aisle", seed=4)
    save_scenario(s, tmp_path / "a.toml")
    assert load_scenario(tmp_path / "a.toml") == s


def _base():
    return {
        "name": "t",
        "map": {"boundary": [[0, 0], [10, 0], [10, 6], [0, 6]], "circles": [[5, 3, 0.4]]},
        "regions": [{"name": "all", "box": [1, 1, 9, 5]}],
        "robot": {"start": [1.0, 1.0, 0.0]},
        "pedestrians": [{"start": [3.0, 2.0], "goal": [8.0, 4.0]},
                        {"start": [7.0, 2.0], "regions": ["all"]},
                        {"start": [3.0, 4.5], "standing": True},
                        {"start": [8.0, 5.0], "goal": [2.0, 2.0], "class": "walker", "radius": 0.4}],
    }


def _write(tmp_path, data, suffix=".toml"):
    p = tmp_path / f"scn{suffix}"
    p.write_text(json.dumps(data) if suffix == ".json" else to_toml(data))
    return p


def test_base_file_is_valid(tmp_path):
    s = load_scenario(_write(tmp_path, _base()))
    assert len(s.pedestrians) == 4
    assert s.pedestrians[3].agent_class == AgentClass.WALKER
    assert s.pedestrians[2].standing


def _refusal(tmp_path, mutate):
    """The file of ``_base()`` changed by ``mutate``, and the message of load_scenario's ValueError on it."""
    d = _base()
    mutate(d)
    p = _write(tmp_path, d)
    with pytest.raises(ValueError) as e:
        load_scenario(p)
    return p, str(e.value)


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d.update(colour="red"), "colour"),
    (lambda d: d["pedestrians"][1].update(sped=1.0), "pedestrians[1]"),
    (lambda d: d["robot"].update(wheels=4), "robot"),
    (lambda d: d["map"].update(walls=[]), "map"),
])
def test_unknown_keys_are_rejected(tmp_path, mutate, field):
    p, msg = _refusal(tmp_path, mutate)
    assert str(p) in msg and "unknown key" in msg and field in msg


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d["pedestrians"][3].update(radius=-0.3), "pedestrians[3].radius"),
    (lambda d: d["pedestrians"][0].update(speed=-1.0), "pedestrians[0].speed"),
    (lambda d: d["robot"].update(radius=-0.3), "robot.radius"),
    (lambda d: d["map"]["circles"][0].__setitem__(2, -0.4), "map.circles[0].r"),
    (lambda d: d["pedestrians"][1].update(start=[5.0, 3.1]), "pedestrians[1].start"),      # inside the pillar
    (lambda d: d["pedestrians"][1].update(start=[9.9, 3.0]), "pedestrians[1].start"),      # in the wall
    (lambda d: d["pedestrians"][1].update(start=[12.0, 3.0]), "pedestrians[1].start"),     # outside the room
    (lambda d: d["pedestrians"][1].update(start=[3.2, 2.1]), "pedestrians[1].start"),      # overlaps [0]
    (lambda d: d["pedestrians"][0].update(start=[1.2, 1.2]), "pedestrians[0].start"),      # overlaps the robot
    (lambda d: d["robot"].update(start=[0.1, 3.0, 0.0]), "robot.start"),
    (lambda d: d["pedestrians"][0].update(goal=[5.0, 3.0]), "pedestrians[0].goal"),        # goal in a pillar
    (lambda d: d["pedestrians"][0].update(waypoints=[[2, 2], [11, 2]]), "pedestrians[0].waypoints[1]"),
    (lambda d: d["pedestrians"][1].update(regions=["nowhere"]), "pedestrians[1].regions[0]"),
    (lambda d: d["pedestrians"][3].update({"class": "bicycle"}), "pedestrians[3].class"),
    (lambda d: d["robot"].update(controller="teleop"), "robot.controller"),
    (lambda d: d["robot"].update(controller="waypoints"), "robot.waypoints"),
    (lambda d: d["pedestrians"][0].update(start=[3.0]), "pedestrians[0].start"),
    (lambda d: d["pedestrians"][0].update(start="here"), "pedestrians[0].start"),
    (lambda d: d["pedestrians"][0].pop("goal"), "pedestrians[0].goal"),                    # walking, no target
    (lambda d: d["regions"][0].update(box=[5, 5, 1, 1]), "regions[0].box"),
    (lambda d: d["pedestrians"][2].update(group=-2), "pedestrians[2].group"),
    (lambda d: d["pedestrians"][2].update(standing="yes"), "pedestrians[2].standing"),
])
def test_impossible_values_name_the_field_and_the_file(tmp_path, mutate, field):
    p, msg = _refusal(tmp_path, mutate)
    assert msg.startswith(f"{p}: {field}"), msg


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_nan_is_rejected(tmp_path, suffix):
    p = tmp_path / f"nan{suffix}"
    if suffix == ".toml":
        d = _base()
        text = to_toml(d).replace('start = [3.0, 2.0]', 'start = [nan, 2.0]')
        assert "nan" in text
        p.write_text(text)
    else:
        d = _base()
        d["pedestrians"][0]["speed"] = float("nan")
        p.write_text(json.dumps(d))          # json writes NaN, Python's json reads it
    with pytest.raises(ValueError) as e:
        load_scenario(p)
    field = "pedestrians[0].start" if suffix == ".toml" else "pedestrians[0].speed"
    assert str(e.value).startswith(f"{p}: {field}") and "finite" in str(e.value)


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ValueError, match="cannot read"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = ")
    with pytest.raises(ValueError, match="not a valid scenario file"):
        load_scenario(bad)
    binary = tmp_path / "scan.toml"           # a binary file by mistake: was a UnicodeDecodeError traceback
    binary.write_bytes(b"name = 'x'\n\xff\xfe\x00")
    with pytest.raises(ValueError, match=rf"^{binary}: not a text scenario file: byte 11 \(b'\\xff'\) is not UTF-8"):
        load_scenario(binary)


def test_programmatic_construction_is_validated_too():
    mp = MapSpec(boundary=((0, 0), (6, 0), (6, 6), (0, 6)))
    ok = Scenario(name="x", map=mp, pedestrians=(PedestrianSpec(start=(2, 2), goal=(4, 4)),),
                  robot=RobotSpec(start=(5, 5, 0)))
    assert ok.pedestrians[0].start == (2, 2)
    with pytest.raises(ValueError, match=r"pedestrians\[1\]\.start"):
        Scenario(name="x", map=mp, pedestrians=(PedestrianSpec(start=(2, 2), goal=(4, 4)),
                                                PedestrianSpec(start=(2.1, 2), goal=(4, 4))),
                 robot=RobotSpec(start=(5, 5, 0)))
    with pytest.raises(ValueError, match=r"pedestrians\[0\]\.heading"):
        Scenario(name="x", map=mp, pedestrians=(PedestrianSpec(start=(2, 2), goal=(4, 4), heading=math.inf),),
                 robot=RobotSpec(start=(5, 5, 0)))


def test_with_pedestrians():
    s = make_scenario("hall", seed=0)
    fewer = s.with_pedestrians(3)
    assert fewer.pedestrians == s.pedestrians[:3]
    more = s.with_pedestrians(len(s.pedestrians) + 4, seed=1)
    assert more.pedestrians[:len(s.pedestrians)] == s.pedestrians and len(more.pedestrians) == len(s.pedestrians) + 4
    assert more == s.with_pedestrians(len(s.pedestrians) + 4, seed=1)
    with pytest.raises(ValueError, match="num_pedestrians"):
        s.with_pedestrians(-1)


# --- materials ------------------------------------------------------------------------------------------
def test_lobby_shows_materials_and_the_laser_sees_them(tmp_path):
    import dataclasses
    from crowdsim.sim.world import World
    s = load_scenario(EXAMPLES / "lobby.toml")
    assert s.map.boundary_material == ("glass", "wood", "painted_wall", "painted_wall")
    assert [m.name for m in s.materials] == ["marble"] and s.materials[0].reflectivity == 0.7
    assert s.pedestrians[0].legs == "dark_trousers"
    w = World(s, seed=0)
    g = w.sweep_geometry(w.robot.scanner_pose)
    # the glass edge is not a wall the laser can hit, but it is known as glass
    np.testing.assert_array_equal(np.c_[g.glass_a, g.glass_b], [[0.0, 0.0, 16.0, 0.0]])
    assert g.num_segments == 4 + 3                               # the desk's four edges, three opaque walls
    assert sorted(g.seg_reflectivity.tolist()) == [0.1] * 4 + [0.35, 0.6, 0.6]
    assert g.circ_reflectivity[:4].tolist() == [0.4, 0.4, 0.7, 0.7]
    legs = g.circ_object == w.ids[0]
    assert np.all(g.circ_reflectivity[legs] == 0.08)
    # and the file round-trips
    save_scenario(s, tmp_path / "again.toml")
    again = load_scenario(tmp_path / "again.toml")
    assert dataclasses.replace(again, source=s.source) == s


@pytest.mark.parametrize("patch, match", [
    ({"material": "cardboard"}, r"map.material = 'cardboard': unknown material"),
    ({"circle_materials": ["steel"]}, r"map.circle_materials"),
    ({"boundary_material": ["glass", "wood"]}, r"map.boundary_material"),
])
def test_bad_materials_name_the_field(tmp_path, patch, match):
    data = {"map": {"boundary": [[0, 0], [8, 0], [8, 6], [0, 6]], "circles": [[4, 3, 0.3], [6, 3, 0.3]], **patch},
            "pedestrians": [{"start": [1, 1], "goal": [7, 5]}]}
    with pytest.raises(ValueError, match=match):
        scenario_from_dict(data, source="s.toml")


def test_a_bad_own_material_is_refused():
    data = {"map": {"boundary": [[0, 0], [8, 0], [8, 6], [0, 6]], "material": "mine"},
            "materials": {"mine": {"reflectivity": 0.0}}, "pedestrians": [{"start": [1, 1], "goal": [7, 5]}]}
    with pytest.raises(ValueError, match="reflectivity"):
        scenario_from_dict(data, source="s.toml")
