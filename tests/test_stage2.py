import dataclasses
import json

import numpy as np
import pytest
import torch

from midas.algos.online import Stage2Run, check_stage2
from midas.checkpoint import seal
from midas.config import EnvConfig, ReplayConfig, StageIIConfig, get_preset
from midas.data.replay import episode_to_chunks
from midas.envs.resets import FixedReset
from midas.errors import MidasError
from midas.policies import GeneralistPolicy
from midas.policies.loading import load_policy

TINY = StageIIConfig(bottleneck_dim=8, hidden=(32, 32, 32), num_critics=2, candidates=4, elites=2, parl_steps=2,
                     critic_updates_per_step=1, actor_updates_per_step=1, warmup_env_steps=10, warmup_steps=4,
                     warmup_updates=1, online_env_steps=15, eval_every=10, eval_episodes=2, curve_eval_episodes=2,
                     checkpoint_every=5, fresh_base_samples=False, demo_warmup_passes=1)


def tiny_config(**stage2):
    config = get_preset("cpu")
    return dataclasses.replace(config, env=EnvConfig(max_episode_steps=50), replay=ReplayConfig(batch_size=8),
                               stage2=dataclasses.replace(TINY, **stage2))


def make_run(base, demo, run_dir, config=None, seed=0):
    """A tiny Stage II run of door-unlock on ``base`` (a policy folder, loaded as midas rl loads --base)."""
    return Stage2Run(load_policy(base), "door-unlock", FixedReset(tuple(demo.config)), [demo],
                     config or tiny_config(), run_dir, seed=seed, quiet=True)


def test_tiny_stage2_run_end_to_end(tiny_base, door_unlock_demo, tmp_path):
    run = make_run(tiny_base, door_unlock_demo, tmp_path / "run")
    result = run.train()
    assert result["episodes"] == 2
    rows = [json.loads(line) for line in (tmp_path / "run/metrics.jsonl").read_text().splitlines()]
    phases = [r["phase"] for r in rows]
    assert phases[0] == "demo-warmup" and phases.index("collect") < phases.index("warmup") < phases.index("online")
    assert phases[-1] == "eval"
    assert run.counters.online_env_steps >= 15 and run.counters.warmup_step == 4
    # B holds the demo's chunk windows (one per step), the collected and the online episodes (5 chunks each at a
    # 50-step limit); the demo warmup made one pass over the windows
    demo_windows = len(episode_to_chunks(door_unlock_demo, EnvConfig(), stride=1)["state"])
    assert run.counters.demo_warmup_step == demo_windows
    assert len(run.replay.main) == demo_windows + 5 * (run.counters.episodes)
    assert (tmp_path / "run/learning_curve.png").exists() and (tmp_path / "run/final_eval.json").exists()
    walls = [r["wall_s"] for r in rows]
    assert walls == sorted(walls) and walls[-1] > 0


def test_resume_reaches_the_same_state(tiny_base, door_unlock_demo, tmp_path):
    full = make_run(tiny_base, door_unlock_demo, tmp_path / "full", seed=1)
    full.train()
    short = tiny_config(online_env_steps=5)  # stops after the first online episode: "interrupted"
    make_run(tiny_base, door_unlock_demo, tmp_path / "split", short, seed=1).train()
    state = json.loads((tmp_path / "split/state/state.json").read_text())
    state["counters"]["phase"] = "online"  # as if killed right after that checkpoint (sealed again: an edit is refused)
    unsealed = {k: v for k, v in state.items() if k not in ("files", "checksum")}
    (tmp_path / "split/state/state.json").write_text(json.dumps(seal(tmp_path / "split/state", unsealed)))
    resumed = make_run(tiny_base, door_unlock_demo, tmp_path / "split", seed=1)
    assert resumed.counters.wall_seconds == state["counters"]["wall_seconds"] > 0
    resumed.train()
    assert resumed.wall_seconds() > state["counters"]["wall_seconds"]  # the resumed invocation adds its own time
    a, b = full.agent.tensors(), resumed.agent.tensors()
    for name in a:
        torch.testing.assert_close(b[name], a[name], rtol=0, atol=0, msg=name)
    assert len(full.replay.main) == len(resumed.replay.main)
    np.testing.assert_array_equal(full.replay.main.arrays()["chunk"], resumed.replay.main.arrays()["chunk"])


def test_extending_a_finished_run_matches_a_longer_run(tiny_base, door_unlock_demo, tmp_path):
    make_run(tiny_base, door_unlock_demo, tmp_path / "full", tiny_config(online_env_steps=20), seed=1).train()
    make_run(tiny_base, door_unlock_demo, tmp_path / "split", tiny_config(online_env_steps=10), seed=1).train()
    first_final = json.loads((tmp_path / "split/final_eval.json").read_text())
    extended = make_run(tiny_base, door_unlock_demo, tmp_path / "split", tiny_config(online_env_steps=20), seed=1)
    assert extended.counters.phase == "online"
    extended.train()
    assert json.loads((tmp_path / "split/final_eval_10.json").read_text()) == first_final
    assert json.loads((tmp_path / "split/policy/config.json").read_text())["online_env_steps"] == 20  # rewritten
    assert (tmp_path / "split/final_eval.json").exists()
    saved = json.loads((tmp_path / "split/config.json").read_text())
    assert saved["config"]["stage2"]["online_env_steps"] == 20
    # the run folder keeps the provenance of the invocation that made it and of the one that extended it
    assert saved["provenance"]["started"] and len(saved["resumed"]) == 1
    assert json.loads((tmp_path / "split/final_eval.json").read_text())["provenance"]["finished"]

    def rows(name):  # the same episodes and evaluations at the same counters, whatever the wall-clock
        lines = (tmp_path / name / "metrics.jsonl").read_text().splitlines()
        return [{k: v for k, v in json.loads(line).items() if k != "wall_s"} for line in lines]

    assert rows("split") == rows("full")
    assert sum(r["phase"] == "eval" for r in rows("split")) == 3  # at 0, 10 and 20 online chunks


def test_base_with_another_chunk_length_is_refused(tiny_base, door_unlock_demo, tmp_path):
    config = dataclasses.replace(tiny_config(), env=EnvConfig(chunk_size=8, max_episode_steps=50))
    with pytest.raises(MidasError, match="chunks of shape"):  # what midas rl checks before it writes a run folder
        check_stage2(GeneralistPolicy.load(tiny_base), config)
    with pytest.raises(MidasError, match="chunks of shape"):
        make_run(tiny_base, door_unlock_demo, tmp_path / "run", config)
    with pytest.raises(MidasError, match="stage2.distillation is 'nope'"):  # the agent's options, without a run
        check_stage2(GeneralistPolicy.load(tiny_base), tiny_config(distillation="nope"))


def test_base_with_another_action_size_is_refused(tiny_base, door_unlock_demo, tmp_path):
    from midas.policies import GeneralistConfig

    base = GeneralistPolicy.load(tiny_base)
    three_values = GeneralistPolicy(GeneralistConfig(**{**base.config.__dict__, "action_dim": 3}))
    with pytest.raises(MidasError, match=r"chunks of shape \(10, 3\): expected \(10, 4\)"):
        Stage2Run(three_values, "door-unlock", FixedReset(tuple(door_unlock_demo.config)), [door_unlock_demo],
                  tiny_config(), tmp_path / "run", seed=0, quiet=True)
    assert not (tmp_path / "run").exists()


def test_fractional_updates_per_step_carry_over(tiny_base, door_unlock_demo, tmp_path):
    run = make_run(tiny_base, door_unlock_demo, tmp_path / "run")
    assert [run._owed("actor_updates_owed", 0.25) for _ in range(8)] == [0, 0, 0, 1, 0, 0, 0, 1]
    assert [run._owed("critic_updates_owed", 2.5) for _ in range(4)] == [2, 3, 2, 3]


def test_actor_updates_start_after_actor_start_env_steps(tiny_base, door_unlock_demo, tmp_path):
    run = make_run(tiny_base, door_unlock_demo, tmp_path / "run", tiny_config(actor_start_env_steps=10))
    online_steps_at_update = []
    update = run.agent.actor_update
    run.agent.actor_update = lambda batch: (online_steps_at_update.append(run.counters.online_env_steps),
                                            update(batch))[1]
    run.train()
    # episodes are 5 chunks long; actor updates follow only the episodes that end at online step 10 or later
    assert online_steps_at_update and min(online_steps_at_update) >= 10
    assert len(online_steps_at_update) == 5 * sum(1 for s in range(5, run.counters.online_env_steps + 1, 5) if s >= 10)


@pytest.mark.parametrize("noise", [0.0, 0.3])
def test_collection_noise_perturbs_the_executed_chunks_of_b_warm(tiny_base, door_unlock_demo, tmp_path, noise):
    run = make_run(tiny_base, door_unlock_demo, tmp_path / "run", tiny_config(collect_noise_std=noise))
    run.run_episode(use_actor=False)
    rows = run.replay.main.arrays()
    new = slice(len(rows["chunk"]) - 5, None)  # the collected episode's 5 chunks, after the demo's
    gap = np.abs(rows["chunk"][new] - np.clip(rows["base_chunk"][new], -1, 1))
    assert (gap.max() > 0.05) == (noise > 0)


@pytest.mark.parametrize("stride", [0, 1])
def test_demo_windows_switch_success_balancing_on_from_the_start(tiny_base, door_unlock_demo, tmp_path, stride):
    run = make_run(tiny_base, door_unlock_demo, tmp_path / "run",
                   dataclasses.replace(tiny_config(demo_chunk_stride=stride), replay=ReplayConfig(batch_size=64)))
    steps = int(np.argmax(door_unlock_demo.successes)) + 1
    assert len(run.replay.success) == (steps if stride == 1 else -(-steps // 10))
    n_main, n_success = run.replay.split(64)
    # B_succ joins every batch once it holds replay.success_min_size (20) transitions: one demo's windows do
    assert (n_success == 13) == (len(run.replay.success) >= 20)
    assert n_success == (13 if stride == 1 else 0)


@pytest.mark.parametrize("noise", [0.0, 0.3])
def test_base_proposal_noise_is_what_the_actor_sees_and_what_is_stored(tiny_base, door_unlock_demo, tmp_path, noise):
    run = make_run(tiny_base, door_unlock_demo, tmp_path / "run",
                   tiny_config(base_proposal_noise_std=noise, exploration_std=0.0, online_action="mean"))
    run.run_episode(use_actor=True)
    rows = run.replay.main.arrays()
    new = slice(len(rows["chunk"]) - 5, None)  # the episode's 5 chunks, after the demo's windows
    # pi_base^K's chunk from the flow noise the episode drew, without the proposal noise
    clean = run.base.chunk(rows["state"][new], run.env.instruction, torch.from_numpy(rows["noise"][new])).numpy()
    gap = np.abs(rows["base_chunk"][new] - (np.clip(clean, -1, 1) if noise else clean))
    assert (gap.max() > 0.05) == (noise > 0)
    # the actor acted on the stored (noisy) proposal: its mean chunk there is what was executed
    with torch.no_grad():
        acted = run.agent.actor.mean_action(torch.from_numpy(rows["embedding"][new]),
                                            torch.from_numpy(rows["base_chunk"][new]))
    executed = rows["chunk"][new].reshape(5, -1)
    full = rows["steps"][new] == 10  # chunks cut short by the episode's end hold padded actions
    np.testing.assert_allclose(executed[full], acted.numpy()[full], atol=1e-5)
