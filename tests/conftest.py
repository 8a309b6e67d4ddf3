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


@pytest.fixture(scope="session")
def tiny_base(tmp_path_factory):
    """A tiny untrained generalist checkpoint whose instruction embeddings are cached (no language model at load)."""
    from midas.envs.tasks import TASKS
    from midas.policies import GeneralistConfig, GeneralistPolicy

    policy = GeneralistPolicy(GeneralistConfig(width=32, backbone_layers=2, heads=2, ffn_width=64, head_width=64,
                                               head_layers=1))
    policy.encoder([TASKS[t].instruction for t in ("door-unlock", "door-lock", "drawer-open")])
    folder = tmp_path_factory.mktemp("base") / "policy"
    policy.save(folder)
    return folder
