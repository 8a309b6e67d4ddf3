import warnings

import pytest

warnings.filterwarnings("ignore", module="gymnasium")
warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")


@pytest.fixture(scope="session")
def door_unlock_demo():
    """One scripted door-unlock demonstration (about 40 steps) at a fixed configuration."""
    from midas.envs.experts import ScriptedExpert, run_expert_episode
    from midas.envs.metaworld_env import ChunkedMetaWorldEnv

    env = ChunkedMetaWorldEnv("door-unlock", "fixed", seed=0)
    episode = run_expert_episode(env, ScriptedExpert("door-unlock"), seed=0)
    assert episode.success
    return episode
