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


def relabel(episode, task: str, shift: float = 0.0):
    """``episode`` claiming to show ``task`` (its states shifted by ``shift``: other demonstrations), for the checks
    of what inputs claim; nothing trains on it."""
    import dataclasses

    from midas.envs.tasks import TASKS

    return dataclasses.replace(episode, task=task, instruction=TASKS[task].instruction, states=episode.states + shift)


@pytest.fixture(scope="session")
def door_unlock_demos(door_unlock_demo, tmp_path_factory):
    """A dataset folder holding the one door-unlock demonstration."""
    from midas.data.episodes import write_episodes

    folder = tmp_path_factory.mktemp("demos") / "door-unlock"
    write_episodes(folder, [door_unlock_demo])
    return folder


@pytest.fixture(scope="session")
def tiny_stage1(tiny_base, door_unlock_demo, tmp_path_factory):
    """A Stage I run folder of door-unlock (2 steps on the tiny base): its config.json records tasks ['door-unlock']."""
    from midas.algos.stage1 import train_stage1
    from midas.config import FlowTrainConfig, StageIConfig

    folder = tmp_path_factory.mktemp("stage1") / "bc"
    config = StageIConfig(lora_rank=4, lora_alpha=4, train=FlowTrainConfig(steps=2, batch_size=4, warmup_steps=1,
                                                                           decay_steps=2))
    train_stage1(tiny_base, [door_unlock_demo], config, folder, seed=0, quiet=True)
    return folder
