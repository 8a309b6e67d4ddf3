"""The RL baselines (DSRL, DICE-RL) and the MiDAS ablations on the shared Stage II loop."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from midas.algos.dice_rl import DiceRLAgent
from midas.algos.dsrl import DSRLAgent
from midas.algos.residual import ResidualAgent, success_bc_loss
from midas.config import DiceRLConfig, DSRLConfig, EnvConfig, FilteredBCConfig, StageIIConfig, get_preset
from midas.envs.resets import FixedReset
from midas.errors import MidasError
from midas.rl.losses import anchor_mask, refine_elites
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
    torch.manual_seed(0)  # the initial critics, so that they start away from the target as asserted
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
            metrics = agent.actor_update(data)
        std = agent.actor.distribution(data["embedding"], data["base_chunk"])[1].mean().item()
        assert metrics["actor_std"] == pytest.approx(std)  # logged after the step, as the run summary reads it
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


class PeakedCritics(torch.nn.Module):
    """Stand-in critics (the interface PA-RL uses) whose Q = -||a - (a_base + shift)||^2 peaks at a known chunk."""

    def __init__(self, shift: float):
        super().__init__()
        self.shift, self.dummy = shift, torch.nn.Parameter(torch.zeros(1))

    def state_features(self, embedding, context):
        return context.flatten(1)[None] + self.shift  # [1, B, A']: the peak

    def q_from_features(self, features, chunk):
        return -(chunk - features[0][:, None]).pow(2).sum(-1)[None] + 0 * self.dummy


@pytest.mark.parametrize("shift, steps, expected_gap", [(0.0, 0, 0.0), (0.2, 200, 0.2), (0.9, 200, 0.3)])
def test_dice_parl_target_is_the_best_refined_chunk_within_the_residuals_reach(shift, steps, expected_gap):
    # Q peaks at the base chunk: the zero residual wins the ranking and is the target. Q peaks 0.2 above the base: the
    # ascent reaches it. Q peaks 0.9 above: the ascent stops at the residual's reach, alpha = 0.3.
    config = dataclasses.replace(TINY_DICE, policy_extraction="parl", residual_scale=0.3, parl_candidates=6,
                                 parl_elites=3, parl_steps=steps, parl_step_size=0.05)
    agent = DiceRLAgent(6, CHUNK, config)
    agent.critics = PeakedCritics(shift)
    data = batch() | {"base_chunk": torch.zeros(5, *CHUNK)}  # a_base = 0: the reach lies inside [-1, 1]
    metrics = agent.actor_update(data)
    assert metrics["target_base_gap"] == pytest.approx(expected_gap, abs=1e-4)


def test_dice_parl_regresses_the_actors_mean_onto_the_target():
    torch.manual_seed(0)
    config = dataclasses.replace(TINY_DICE, policy_extraction="parl", residual_scale=0.5, parl_candidates=4,
                                 parl_elites=2, parl_steps=100, parl_step_size=0.05, actor_lr=1e-2)
    agent = DiceRLAgent(6, CHUNK, config)
    agent.critics = PeakedCritics(0.25)
    data = batch()
    losses = [agent.actor_update(data)["actor_loss"] for _ in range(60)]
    assert losses[-1] < 0.1 * losses[0]
    gap = agent.actor.mean_action(data["embedding"], data["base_chunk"]) - data["base_chunk"].flatten(1)
    assert gap.mean().item() == pytest.approx(0.25, abs=0.05)


def test_dice_parl_runs_on_the_shared_loop(tiny_base, door_unlock_demo, tmp_path):
    dice = dataclasses.replace(TINY_DICE, policy_extraction="parl", parl_candidates=3, parl_elites=2, parl_steps=2)
    run = make_run(tiny_base, door_unlock_demo, tmp_path / "run", dataclasses.replace(
        tiny_config(algorithm="dice-rl"), dice_rl=dice))
    run.train()
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    gaps = [r["target_base_gap"] for r in rows if "target_base_gap" in r]
    assert gaps and all(0.0 <= gap <= dice.residual_scale + 1e-6 for gap in gaps)


def test_dice_rejects_an_unknown_policy_extraction():
    with pytest.raises(MidasError, match="dice_rl.policy_extraction"):
        DiceRLAgent(6, CHUNK, dataclasses.replace(TINY_DICE, policy_extraction="sac"))
    with pytest.raises(MidasError, match="dice_rl.parl_elites"):
        DiceRLAgent(6, CHUNK, dataclasses.replace(TINY_DICE, policy_extraction="parl", parl_candidates=2, parl_elites=4))


def test_dice_held_exploration_noise_moves_whole_chunks_online_and_not_in_evaluation():
    torch.manual_seed(0)
    dice = dataclasses.replace(TINY_DICE, actor_init_std=1e-3, exploration_std=0.1, exploration_noise="chunk")
    agent = DiceRLAgent(6, CHUNK, dice)
    embedding, base = torch.randn(2000, 6), (torch.rand(2000, *CHUNK) - 0.5) * 0.5
    mean = agent.actor.mean_action(embedding, base).view(-1, *CHUNK)
    offset = agent.act(embedding, base)[0] - mean
    assert (offset[:, 1:] - offset[:, :1]).abs().mean() < 0.01  # held over the steps (up to the residual's own sample)
    assert 0.09 < offset[:, 0].std().item() < 0.11
    torch.testing.assert_close(agent.act(embedding, base, deterministic=True)[0], mean)
    plain = DiceRLAgent(6, CHUNK, dataclasses.replace(dice, exploration_std=0.0))
    plain.actor.load_state_dict(agent.actor.state_dict())
    assert (plain.act(embedding, base)[0] - mean).abs().mean() < 0.01  # its own sample only
    for field, value in [("exploration_std", -0.1), ("exploration_noise", "pink")]:
        with pytest.raises(MidasError, match=f"dice_rl.{field}"):
            DiceRLAgent(6, CHUNK, dataclasses.replace(TINY_DICE, **{field: value}))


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


# -- resume: every agent, and Filtered BC ----------------------------------------------------------------------------
class Interrupted(Exception):
    """What a kill between two checkpoints does to a run, raised from inside it."""


def die_on(owner, method: str, when) -> None:
    """Make ``owner.method`` raise :class:`Interrupted` on the first call for which ``when(call number)`` holds."""
    real, calls = getattr(owner, method), []

    def dying(*args, **kwargs):
        calls.append(None)
        if when(len(calls)):
            raise Interrupted(method)
        return real(*args, **kwargs)

    setattr(owner, method, dying)


def rows(run_dir, drop=("wall_s",)):
    """metrics.jsonl without the wall-clock: the same rows for a resumed run as for an uninterrupted one."""
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    return [{k: v for k, v in json.loads(line).items() if k not in drop} for line in lines]


def assert_same_run(resumed, full):
    """Agent weights, optimiser states, replay, counters, metrics, final evaluation and policy/ all equal."""
    from midas.checkpoint import optimizer_state

    a, b = full.agent.tensors(), resumed.agent.tensors()
    assert a.keys() == b.keys()
    for name in a:
        torch.testing.assert_close(b[name], a[name], rtol=0, atol=0, msg=name)
    for name, optimizer in full.agent.optimizers().items():  # DSRL's temperature optimiser too
        (full_tensors, full_meta), (tensors, meta) = (optimizer_state(o.agent.optimizers()[name], name)
                                                      for o in (full, resumed))
        assert meta == full_meta and tensors.keys() == full_tensors.keys(), name
        for key in tensors:
            torch.testing.assert_close(tensors[key], full_tensors[key], rtol=0, atol=0, msg=key)
    for buffer in ("main", "success"):
        ours, theirs = getattr(resumed.replay, buffer).arrays(), getattr(full.replay, buffer).arrays()
        assert ours.keys() == theirs.keys()
        for key in ours:
            np.testing.assert_array_equal(ours[key], theirs[key], err_msg=f"{buffer}.{key}")
    counters = lambda run: {k: v for k, v in run.counters.__dict__.items() if k != "wall_seconds"}  # noqa: E731
    assert counters(resumed) == counters(full)
    assert rows(resumed.run_dir) == rows(full.run_dir)
    finals = [json.loads((run.run_dir / "final_eval.json").read_text()) for run in (resumed, full)]
    assert [(f["successes"], f["lengths"]) for f in finals[:1]] == [(f["successes"], f["lengths"]) for f in finals[1:]]
    from safetensors.torch import load_file

    actors = [load_file(str(run.run_dir / "policy/actor.safetensors")) for run in (resumed, full)]
    assert all(torch.equal(actors[0][k], actors[1][k]) for k in actors[1]) and actors[0].keys() == actors[1].keys()


# where each interruption strikes: the n-th call of an agent or run method, in a phase
INTERRUPTIONS = {
    "collect": ("run", "run_episode", lambda run, n: n == 2),  # the second collection episode: no checkpoint yet
    "warmup": ("agent", "warmup_actor_update", lambda run, n: run.counters.phase == "warmup" and n >= 2),
    "online": ("agent", "actor_update", lambda run, n: n == 12),  # inside the third online episode's updates
}


@pytest.fixture(scope="module")
def uninterrupted(tiny_base, door_unlock_demo, tmp_path_factory):
    """The finished uninterrupted run of each agent, by algorithm (made once for the module)."""
    made = {}

    def run_of(algorithm):
        if algorithm not in made:
            run = make_run(tiny_base, door_unlock_demo, tmp_path_factory.mktemp(algorithm) / "full",
                           agent_config(algorithm, checkpoint_every=10), seed=3)
            run.train()
            made[algorithm] = run
        return made[algorithm]

    return run_of


@pytest.mark.parametrize("algorithm, where", [(a, w) for a in ("midas", "dice-rl", "dsrl") for w in INTERRUPTIONS
                                              if (a, w) != ("dsrl", "warmup")])  # DSRL has no offline warmup
def test_every_agent_resumes_an_interrupted_run_to_the_state_of_an_uninterrupted_one(
        algorithm, where, uninterrupted, tiny_base, door_unlock_demo, tmp_path):
    full = uninterrupted(algorithm)
    config = agent_config(algorithm, checkpoint_every=10)
    split = make_run(tiny_base, door_unlock_demo, tmp_path / "split", config, seed=3)
    owner, method, when = INTERRUPTIONS[where]
    die_on(split if owner == "run" else split.agent, method, lambda n: when(split, n))
    with pytest.raises(Interrupted):
        split.train()
    assert not (tmp_path / "split/final_eval.json").exists()
    resumed = make_run(tiny_base, door_unlock_demo, tmp_path / "split", config, seed=3)
    if where == "online":  # resumed from the checkpoint at 10 online chunks, before the evaluation logged there
        assert resumed.counters.online_env_steps == 10 and resumed.counters.phase == "online"
    resumed.train()
    assert_same_run(resumed, full)


TINY_FBC = FilteredBCConfig(rounds=2, rollouts_per_round=2, steps_per_round=4, batch_size=4, eval_every_rounds=1)


def fbc_config():
    """Filtered BC at a tiny size: 2 rounds of 2 rollouts of at most 50 steps and 4 Stage I steps (a checkpoint after
    2), evaluations of 2 episodes."""
    cpu = get_preset("cpu")
    return dataclasses.replace(cpu, env=EnvConfig(max_episode_steps=50), filtered_bc=TINY_FBC,
                               stage1=dataclasses.replace(cpu.stage1, train=dataclasses.replace(cpu.stage1.train,
                                                                                                checkpoint_every=2)),
                               stage2=dataclasses.replace(cpu.stage2, curve_eval_episodes=2, eval_episodes=2))


def succeeding_rollouts(patch, demo, die_at_evaluation=None):
    """Real rollouts and evaluations, except that each round's last rollout is the demonstration (under the round's
    seed), so that every round keeps a success; the ``die_at_evaluation``-th evaluation is interrupted."""
    from midas.algos import filtered_bc

    real, evaluations = filtered_bc.evaluate, []

    def evaluate(policy, task, episodes, reset, seed, env_config=None, quiet=False, record=None):
        if record is None:
            evaluations.append(seed)
            if len(evaluations) == die_at_evaluation:
                raise Interrupted("evaluation")
        result = real(policy, task, episodes, reset, seed, env_config=env_config, quiet=quiet, record=record)
        if record is not None:
            record[-1] = dataclasses.replace(demo, seed=seed, source="rollout")
        return result

    patch.setattr(filtered_bc, "evaluate", evaluate)


def filtered_bc_run(stage1, demo, run_dir):
    from midas.algos.filtered_bc import FilteredBCRun

    return FilteredBCRun(stage1, demo.task, FixedReset(tuple(demo.config)), [demo], fbc_config(), run_dir, seed=1,
                         quiet=True)


@pytest.fixture(scope="module")
def uninterrupted_filtered_bc(tiny_stage1, door_unlock_demo, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("fbc") / "full"
    with pytest.MonkeyPatch.context() as patch:
        succeeding_rollouts(patch, door_unlock_demo)
        filtered_bc_run(tiny_stage1, door_unlock_demo, run_dir).train()
    return run_dir


def interrupt_filtered_bc(patch, where: str, demo) -> None:
    """Where a Filtered BC run is killed, all in its second (last) round unless said otherwise."""
    from midas.algos import filtered_bc

    if where == "evaluation":  # the curve evaluation after the first round (the initial one is the first)
        succeeding_rollouts(patch, demo, die_at_evaluation=2)
        return
    succeeding_rollouts(patch, demo)
    if where == "training":  # Stage I of round 1, just after its checkpoint at step 2
        save = filtered_bc.FlowTrainer._save

        def dying_save(trainer):
            save(trainer)
            if trainer.run_dir.name == "round-1" and trainer.step == 2:
                raise Interrupted(where)

        patch.setattr(filtered_bc.FlowTrainer, "_save", dying_save)
    elif where in ("before commit", "after commit"):  # round 1's policy written, its state.json not yet / just so
        real_save, real_json = filtered_bc.save_stage1_policy, filtered_bc.atomic_write_json

        def dying_save(policy, meta, folder):
            real_save(policy, meta, folder)
            if where == "before commit" and meta["filtered_bc_round"] == 2:
                raise Interrupted(where)

        def dying_json(path, data):
            real_json(path, data)
            if where == "after commit" and path.name == "state.json" and data["round"] == 2:
                raise Interrupted(where)

        patch.setattr(filtered_bc, "save_stage1_policy", dying_save)
        patch.setattr(filtered_bc, "atomic_write_json", dying_json)


@pytest.mark.parametrize("where", ["training", "evaluation", "before commit", "after commit"])
def test_filtered_bc_resumes_an_interrupted_run_to_the_state_of_an_uninterrupted_one(
        where, uninterrupted_filtered_bc, tiny_stage1, door_unlock_demo, tmp_path):
    from safetensors.torch import load_file

    from midas.policies.stage1_policy import ADAPTER_FILE
    from midas.data.episodes import read_episodes

    full, split = uninterrupted_filtered_bc, tmp_path / "split"
    with pytest.MonkeyPatch.context() as patch:
        interrupt_filtered_bc(patch, where, door_unlock_demo)
        with pytest.raises(Interrupted):
            filtered_bc_run(tiny_stage1, door_unlock_demo, split).train()
    with pytest.MonkeyPatch.context() as patch:
        succeeding_rollouts(patch, door_unlock_demo)
        filtered_bc_run(tiny_stage1, door_unlock_demo, split).train()
    ours, theirs = (load_file(str(run / "policy" / ADAPTER_FILE)) for run in (split, full))
    assert ours.keys() == theirs.keys() and all(torch.equal(ours[k], theirs[k]) for k in theirs)
    seeds = [[ep.seed for ep in read_episodes(run / "successes")] for run in (split, full)]
    assert seeds[0] == seeds[1] and len(seeds[0]) == 2  # one success kept per round
    state = lambda run: {k: v for k, v in json.loads((run / "state.json").read_text()).items()  # noqa: E731
                         if k != "wall_seconds"}
    assert state(split) == state(full)
    assert rows(split) == rows(full)
    finals = [json.loads((run / "final_eval.json").read_text()) for run in (split, full)]
    assert (finals[0]["successes"], finals[0]["lengths"]) == (finals[1]["successes"], finals[1]["lengths"])
    assert sorted(p.name for p in split.iterdir() if p.name.startswith("round-")) == []  # no training folder left


def test_filtered_bc_policy_keeps_a_base_named_relative_to_the_working_directory(tiny_base, door_unlock_demo, tmp_path,
                                                                                 monkeypatch):
    import shutil

    from midas.algos.stage1 import train_stage1
    from midas.evaluation import EVAL_SEED_OFFSET, evaluate
    from midas.policies.loading import load_policy
    from tests.test_stage1 import TINY as TINY_STAGE1

    shutil.copytree(tiny_base, tmp_path / "generalist")
    monkeypatch.chdir(tmp_path)  # midas bc --base generalist: its config.json names the base as given, "generalist"
    train_stage1(Path("generalist"), [door_unlock_demo], TINY_STAGE1, Path("bc"), seed=0, quiet=True)
    config = dataclasses.replace(fbc_config(), filtered_bc=dataclasses.replace(TINY_FBC, rounds=1))
    from midas.algos.filtered_bc import FilteredBCRun

    run = FilteredBCRun(Path("bc"), door_unlock_demo.task, FixedReset(tuple(door_unlock_demo.config)),
                        [door_unlock_demo], config, Path("fbc"), seed=1, quiet=True)
    final = run.train()
    meta = json.loads((tmp_path / "fbc/policy/config.json").read_text())
    assert meta["base"] == str((tmp_path / "generalist").resolve())
    policy = load_policy(tmp_path / "fbc")  # a filtered-bc run folder: its policy/, not the run's config.json
    again = evaluate(policy, door_unlock_demo.task, 2, FixedReset(tuple(door_unlock_demo.config)),
                     seed=EVAL_SEED_OFFSET + 1, env_config=config.env, quiet=True)
    assert (again.successes, again.lengths) == (final["successes"], final["lengths"])
