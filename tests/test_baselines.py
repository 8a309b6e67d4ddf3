"""The RL baselines (DSRL, DICE-RL) and the MiDAS ablations on the shared Stage II loop."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from midas.algos.dice_rl import DiceRLAgent, anchor_mask
from midas.algos.dsrl import DSRLAgent
from midas.algos.residual import ResidualAgent, success_bc_loss
from midas.config import DiceRLConfig, DSRLConfig, StageIIConfig
from midas.errors import MidasError
from midas.rl.losses import refine_elites
from midas.rl.networks import ResidualActor
from tests.test_stage2 import make_run, tiny_config

CHUNK = (2, 2)
TINY_DICE = DiceRLConfig(hidden=(16, 16), bottleneck_dim=8, num_critics=2, action_samples=4, collect_env_steps=10,
                         warmup_steps=3, warmup_updates=1, critic_updates_per_step=1, actor_updates_per_step=1)
TINY_DSRL = DSRLConfig(hidden=(16, 16), collect_env_steps=10, updates_per_step=1)


def agent_config(algorithm: str, **stage2):
    """A tiny config of each agent on the shared loop (MiDAS: ``tiny_config``; the baselines: their tiny sections)."""
    config = tiny_config(algorithm=algorithm, **stage2)
    return dataclasses.replace(config, dice_rl=TINY_DICE, dsrl=TINY_DSRL)


def batch(n=5, dim=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"embedding": torch.randn(n, dim, generator=g), "next_embedding": torch.randn(n, dim, generator=g),
            "base_chunk": torch.rand(n, *CHUNK, generator=g) - 0.5, "next_base_chunk": torch.rand(n, *CHUNK, generator=g),
            "chunk": torch.rand(n, *CHUNK, generator=g) - 0.5, "noise": torch.randn(n, *CHUNK, generator=g),
            "reward": -torch.ones(n), "discount": torch.full((n,), 0.9), "terminal": torch.zeros(n),
            "mc_return": torch.full((n,), -5.0), "from_success": torch.zeros(n)}


# -- DSRL ------------------------------------------------------------------------------------------------------------
def test_dsrl_executes_the_base_policy_decoding_the_actors_noise():
    agent = DSRLAgent(6, CHUNK, dataclasses.replace(TINY_DSRL, noise_magnitude=0.7))
    decoded = []

    def decode(noise):
        decoded.append(noise.clone())
        return 2 * noise + 1  # a stand-in base policy whose output identifies the noise it got

    for deterministic in (False, True):
        chunk, noise = agent.act(torch.randn(3, 6), torch.zeros(3, *CHUNK), torch.zeros(3, *CHUNK), decode,
                                 deterministic)
        torch.testing.assert_close(chunk, 2 * decoded[-1] + 1)
        torch.testing.assert_close(noise, decoded[-1])
        assert noise.shape == (3, *CHUNK) and noise.abs().max() <= 0.7  # the full [C, A] noise, in [-m, m]
    assert not torch.equal(decoded[0][0, 0], decoded[0][0, 1])  # not one vector repeated across the chunk
    # evaluation: reproducible given the evaluation's noise, which it does use (stochastic_eval), or not at all
    embedding, eval_noise = torch.randn(3, 6), torch.randn(3, *CHUNK)
    first = agent.act(embedding, None, eval_noise, decode, deterministic=True)[1]
    torch.testing.assert_close(agent.act(embedding, None, eval_noise, decode, deterministic=True)[1], first)
    assert not torch.equal(agent.act(embedding, None, -eval_noise, decode, deterministic=True)[1], first)
    agent.config = dataclasses.replace(agent.config, stochastic_eval=False)
    mean = agent.act(embedding, None, eval_noise, decode, deterministic=True)[1]
    torch.testing.assert_close(agent.act(embedding, None, -eval_noise, decode, deterministic=True)[1], mean)


def test_dsrl_critic_learns_on_the_stored_noise_and_the_temperature_moves():
    agent = DSRLAgent(6, CHUNK, dataclasses.replace(TINY_DSRL, critic_lr=1e-2))
    data = batch() | {"terminal": torch.ones(5)}  # every target is the reward, -1
    q = lambda: agent.critics(data["embedding"], data["noise"].flatten(1)[:, None]).mean().item()  # noqa: E731
    assert abs(q() + 1) > 0.5
    for _ in range(100):
        agent.critic_update(data)
    assert abs(q() + 1) < 0.1  # Q(s, w) at the transitions' stored noise
    alpha = agent.temperature().item()
    agent.actor_update(data)
    assert agent.temperature().item() != alpha


def test_dsrl_run_keeps_demos_out_and_stores_the_noise_of_each_chunk(tiny_base, door_unlock_demo, tmp_path):
    config = tiny_config(algorithm="dsrl")
    config = dataclasses.replace(config, dsrl=TINY_DSRL)
    run = make_run(tiny_base, door_unlock_demo, tmp_path / "run", config)
    run.train()
    rows = run.replay.main.arrays()
    assert len(rows["chunk"]) == 5 * run.counters.episodes  # no demonstration transitions, 5 chunks an episode
    online = slice(len(rows["chunk"]) - 5, None)  # the last episode ran the actor
    decoded = run.base.features(rows["state"][online], run.env.instruction, torch.from_numpy(rows["noise"][online]))[1]
    np.testing.assert_allclose(rows["chunk"][online], decoded.numpy(), atol=1e-5)


# -- DICE-RL ---------------------------------------------------------------------------------------------------------
def test_dice_anchor_is_off_exactly_where_the_filter_holds():
    q_base = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0])
    q_current = torch.tensor([1.0, 0.0, -1.0, 1.0, 1.0])
    mc = torch.tensor([0.9, -0.5, -5.0, 0.0, 0.5])
    # improves & Q-MC=0.1 <= 0.5: off | equal & 0.5 <= 0.5: off | worse: on | 1.0 > 0.5: on | 0.5 <= 0.5: off
    assert anchor_mask(q_current, q_base, mc, 0.5).tolist() == [0.0, 0.0, 1.0, 1.0, 0.0]


def test_dice_penalty_pulls_the_residual_to_zero_only_where_the_anchor_is_on():
    def residual_norm(agent, data):
        delta = agent.actor.sample_squashed(data["embedding"], data["base_chunk"], 16)
        return delta.pow(2).sum(-1).mean().item()

    for anchored in (True, False):
        torch.manual_seed(0)
        agent = DiceRLAgent(6, CHUNK, dataclasses.replace(TINY_DICE, actor_lr=1e-2, actor_init_std=0.3))
        for p in agent.critics.parameters():
            torch.nn.init.zeros_(p)  # a flat critic: only the penalty has a gradient
        with torch.no_grad():
            agent.actor.mean.bias.fill_(0.8)  # start with a large residual
        agent.penalty_mask = lambda b, on=anchored: torch.full((len(b["reward"]),), float(on))
        data = batch()
        start = residual_norm(agent, data)
        for _ in range(20):
            agent.actor_update(data)
        if anchored:
            assert residual_norm(agent, data) < 0.5 * start
        else:
            assert residual_norm(agent, data) == pytest.approx(start, rel=0.2)


def test_dice_critic_target_averages_k_samples_and_stops_at_success():
    agent = DiceRLAgent(6, CHUNK, TINY_DICE)
    data = batch() | {"terminal": torch.ones(5), "reward": torch.zeros(5)}
    assert agent.critic_update(data)["td_target"] == 0.0
    executed = agent.actor.sample(data["embedding"], data["base_chunk"], 200)
    gap = (executed - data["base_chunk"].flatten(1)[:, None]).abs().max()
    assert gap <= TINY_DICE.residual_scale + 1e-6  # a_exec = clip(a_base + alpha delta): within alpha of the base


def test_dice_offline_fraction_decays_linearly():
    agent = DiceRLAgent(6, CHUNK, TINY_DICE)
    assert [round(agent.success_ratio(s), 3) for s in (0, 250, 500, 5000)] == [0.5, 0.3, 0.1, 0.1]


def test_dice_run_keeps_the_demos_as_a_frozen_offline_buffer(tiny_base, door_unlock_demo, tmp_path):
    config = dataclasses.replace(tiny_config(algorithm="dice-rl"), dice_rl=TINY_DICE)
    run = make_run(tiny_base, door_unlock_demo, tmp_path / "run", config)
    run.train()
    demo_chunks = -(-door_unlock_demo.length // 10)
    assert len(run.replay.success) == demo_chunks  # never grown
    assert len(run.replay.main) == 5 * run.counters.episodes  # rollouts only
    rows = run.replay.main.arrays()
    assert np.all(rows["mc_return"] <= 0) and np.all(rows["mc_return"] >= -5)  # -1 per chunk, 5 chunks, discounted


# -- MiDAS ablations -------------------------------------------------------------------------------------------------
def test_additive_residual_stays_within_its_bound_of_the_base_chunk():
    actor = ResidualActor(6, 4, bottleneck_dim=8, hidden=(16, 16), init_std=2.0, residual_scale=0.25)
    base = torch.rand(7, *CHUNK) * 2 - 1
    executed = actor.sample(torch.randn(7, 6), base, 50)
    assert (executed - base.flatten(1)[:, None]).abs().max() <= 0.25 + 1e-6
    assert executed.abs().max() <= 1.0
    with pytest.raises(MidasError, match="nll"):
        ResidualAgent(6, CHUNK, StageIIConfig(residual_scale=0.5, distillation="nll"))


def test_trust_region_bounds_every_policy_chunk_and_the_refined_elites_but_not_the_gripper():
    config = StageIIConfig(bottleneck_dim=8, hidden=(16, 16), num_critics=2, candidates=6, elites=3, parl_steps=20,
                           parl_step_size=0.5, actor_init_std=2.0, trust_region=0.1)
    agent = ResidualAgent(6, CHUNK, config)
    data = batch(n=9)
    base = data["base_chunk"].flatten(1)[:, None]
    executed = agent.act(data["embedding"], data["base_chunk"], None, None)[0].flatten(1)[:, None]
    for chunks in (executed, agent.project(agent.actor.sample(data["embedding"], data["base_chunk"], 40),
                                           data["base_chunk"])):
        arm = (chunks - base).view(*chunks.shape[:2], *CHUNK)[..., :-1]
        assert arm.abs().max() <= 0.1 + 1e-6
        assert (chunks - base).abs().max() > 0.1  # the arm values are capped, so this is the gripper's
    low, high = agent.trust_box(data["base_chunk"])
    refined, _, _ = refine_elites(agent.critics, data["embedding"], agent.project(
        agent.actor.sample(data["embedding"], data["base_chunk"], 6), data["base_chunk"]), 3, 20, 0.5, low, high)
    assert (refined >= low - 1e-6).all() and (refined <= high + 1e-6).all() and refined.abs().max() <= 1.0
    assert "elite_q_after" in agent.actor_update(data)
    off = ResidualAgent(6, CHUNK, dataclasses.replace(config, trust_region=0.0))
    chunks = off.actor.sample(data["embedding"], data["base_chunk"], 5)
    assert torch.equal(off.project(chunks, data["base_chunk"]), chunks)
    with pytest.raises(MidasError, match="trust_region"):
        ResidualAgent(6, CHUNK, dataclasses.replace(config, trust_region=-0.1))


def test_success_bc_penalty_counts_only_rows_from_the_success_buffer():
    agent = ResidualAgent(6, CHUNK, StageIIConfig(bottleneck_dim=8, hidden=(16, 16), num_critics=2))
    data = batch()
    assert success_bc_loss(agent.actor, data).item() == 0.0  # no row from B_succ
    data["from_success"][:2] = 1.0
    mean = agent.actor.mean_action(data["embedding"], data["base_chunk"])
    expected = (mean[:2] - data["chunk"][:2].flatten(1)).pow(2).mean()
    torch.testing.assert_close(success_bc_loss(agent.actor, data), expected)


def test_unknown_algorithm_is_refused(tiny_base, door_unlock_demo, tmp_path):
    with pytest.raises(MidasError, match="algorithm"):
        make_run(tiny_base, door_unlock_demo, tmp_path / "run", tiny_config(algorithm="ppo"))


# -- Filtered BC -----------------------------------------------------------------------------------------------------
def test_filtered_bc_keeps_only_successes_cumulatively_and_resumes(tiny_base, door_unlock_demo, tmp_path, monkeypatch):
    from midas.algos import filtered_bc
    from midas.algos.stage1 import train_stage1
    from midas.config import FilteredBCConfig, get_preset
    from midas.data.episodes import Episode
    from midas.envs.resets import FixedReset
    from tests.test_stage1 import TINY as TINY_STAGE1

    train_stage1(tiny_base, [door_unlock_demo], TINY_STAGE1, tmp_path / "bc", seed=0, quiet=True)
    demo = door_unlock_demo
    failure = Episode(task=demo.task, instruction=demo.instruction, states=demo.states, actions=demo.actions,
                      successes=np.zeros(demo.length, bool), seed=7, source="rollout")
    success = dataclasses.replace(demo, seed=8, source="rollout")
    outcomes = {0: [failure, success, failure], 1: [success, failure, failure]}  # rollouts of round 0 and round 1
    trained_on = []

    def fake_evaluate(policy, task, episodes, reset, seed, env_config=None, quiet=False, record=None):
        if record is not None:
            record.extend(outcomes[seed // 10_000 - 1][:episodes])  # round r collects with seed 10,000 (r + 1)
        from midas.evaluation import EvalResult
        return EvalResult(task, "", {}, seed, episodes, 0.5, (0.1, 0.9), 100.0, None)

    real_dataset = filtered_bc.ChunkDataset.from_episodes
    monkeypatch.setattr(filtered_bc, "evaluate", fake_evaluate)
    monkeypatch.setattr(filtered_bc.ChunkDataset, "from_episodes",
                        lambda episodes, c: (trained_on.append([e.seed for e in episodes]), real_dataset(episodes, c))[1])
    config = dataclasses.replace(get_preset("cpu"), filtered_bc=FilteredBCConfig(
        rounds=2, rollouts_per_round=3, steps_per_round=2, batch_size=4, eval_every_rounds=1))
    run = filtered_bc.FilteredBCRun(tmp_path / "bc", demo.task, FixedReset(tuple(demo.config)), [demo], config,
                                    tmp_path / "fbc", seed=0, quiet=True)
    run.run_round()
    assert trained_on[-1] == [demo.seed, 8] and run.state["kept"] == 1  # the demo and round 0's one success
    resumed = filtered_bc.FilteredBCRun(tmp_path / "bc", demo.task, FixedReset(tuple(demo.config)), [demo], config,
                                        tmp_path / "fbc", seed=0, quiet=True)
    assert resumed.state["round"] == 1
    first_round_seconds = resumed.state["wall_seconds"]
    assert first_round_seconds > 0
    result = resumed.train()
    assert trained_on[-1] == [demo.seed, 8, 8] and resumed.state["kept"] == 2  # cumulative; failures never kept
    assert result["success_rate"] == 0.5 and (tmp_path / "fbc/policy/config.json").exists()
    assert len(trained_on) == 2  # the resumed run did not redo round 0
    rows = [json.loads(line) for line in (tmp_path / "fbc/metrics.jsonl").read_text().splitlines()]
    walls = [r["wall_s"] for r in rows]
    assert walls == sorted(walls) and walls[-1] >= round(first_round_seconds, 1)  # the resumed clock adds on


@pytest.mark.parametrize("field, value", [("collect_noise_std", -0.1), ("residual_scale", -0.5)])
def test_negative_stage2_scales_are_refused(field, value):
    with pytest.raises(MidasError, match=f"stage2.{field}"):
        ResidualAgent(6, CHUNK, dataclasses.replace(StageIIConfig(), **{field: value}))
