"""Issue 26: which environment ``check_env`` passes on with warnings as errors (the README's claim): the
unwrapped one, and ``gymnasium.make``'s with Gymnasium's own wrapped-environment warning as the only one."""
from __future__ import annotations

import warnings

import gymnasium as gym
from gymnasium.utils.env_checker import check_env

import crowdsim  # noqa: F401  (registers crowdsim/Crowd-v0)
from crowdsim.env import CrowdEnv

ENV_ID = "crowdsim/Crowd-v0"


def test_check_env_on_the_wrapped_environment_warns_only_that_it_is_wrapped():
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        check_env(gym.make(ENV_ID, num_pedestrians=3))
    texts = [str(w.message) for w in seen]
    assert len(texts) == 1 and "is different from the unwrapped version" in texts[0], texts
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make(ENV_ID, num_pedestrians=3).unwrapped)


def test_the_docstring_says_which():
    doc = " ".join(CrowdEnv.__doc__.split())
    assert 'check_env(gymnasium.make("crowdsim/Crowd-v0").unwrapped)' in doc
    assert "with one warning only, Gymnasium's own for every wrapped environment" in doc
