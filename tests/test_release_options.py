"""The Stage II choices of the authors' release, each an option of StageIIConfig (issue: MiDAS that works)."""

import dataclasses

import pytest
import torch
from torch import nn

from midas.algos.residual import ResidualAgent
from midas.config import StageIIConfig, get_preset
from midas.errors import MidasError
from midas.rl.losses import best_refined, distillation_loss, refine_elites, warmup_actor_loss
from midas.rl.networks import ResidualActor

CHUNK = (2, 3)  # C = 2 steps of 3 action values: 6 values a chunk
EMBED = 5


def tiny_agent(**overrides) -> ResidualAgent:
    config = dataclasses.replace(StageIIConfig(), bottleneck_dim=4, hidden=(16, 16), num_critics=3, candidates=6,
                                 elites=3, **overrides)
    return ResidualAgent(EMBED, CHUNK, config)


class PeakedCritic(nn.Module):
    """J identical Q functions -||a - peak||^2, peaked at a given chunk per state: [B, A'] -> Q [J, B, K]."""

    def __init__(self, peak: torch.Tensor, num_critics: int = 3):
        super().__init__()
        self.peak, self.num_critics = peak, num_critics

    def state_features(self, embedding, context=None):
        return self.peak

    def q_from_features(self, peak, chunk):
        q = -(chunk - peak[:, None]).pow(2).sum(-1)
        return q[None].expand(self.num_critics, -1, -1)

    def forward(self, embedding, chunk, context=None):
        return self.q_from_features(self.state_features(embedding), chunk)


def batch_with_base(base_chunk: torch.Tensor) -> dict[str, torch.Tensor]:
    b = base_chunk.shape[0]
    return {"embedding": torch.randn(b, EMBED), "base_chunk": base_chunk, "from_success": torch.zeros(b)}


def test_paper_preset_follows_the_release_where_the_text_is_silent():
    stage2 = get_preset("paper").stage2
    assert stage2.critic_layer_norm and stage2.parl_base_candidate and stage2.learn_std
    assert stage2.distillation_target == "best" and stage2.online_action == "mean" and stage2.exploration_std == 0


@pytest.mark.parametrize("base_candidate", [True, False])
def test_base_candidate_wins_when_the_critic_prefers_the_data_and_then_is_the_target(base_candidate):
    torch.manual_seed(0)
    agent = tiny_agent(parl_base_candidate=base_candidate, parl_steps=0, actor_init_std=0.05)
    base = torch.rand(4, *CHUNK) * 2 - 1
    base[:, 0, 0] = 1.7  # out of the box: the candidate is the *clipped* base chunk
    clipped = base.flatten(1).clamp(-1, 1)
    agent.critics = PeakedCritic(clipped)
    metrics = agent.actor_update(batch_with_base(base))
    if base_candidate:  # the best candidate is the clipped base chunk itself, so the target equals it exactly
        assert metrics["target_base_gap"] == 0.0
    else:  # only the actor's samples compete: none of them is the base chunk
        assert metrics["target_base_gap"] > 0.05


@pytest.mark.parametrize("data_candidate", [True, False])
def test_executed_chunk_is_a_candidate_and_the_target_when_the_critic_prefers_it(data_candidate, monkeypatch):
    seen = {}

    def spy(actor, embedding, base_chunk, refined, kind="mse", learn_std=False):
        seen["target"] = refined
        return distillation_loss(actor, embedding, base_chunk, refined, kind, learn_std)

    monkeypatch.setattr("midas.algos.residual.distillation_loss", spy)
    torch.manual_seed(0)
    agent = tiny_agent(parl_data_candidate=data_candidate, parl_steps=0, actor_init_std=0.05)
    base = torch.rand(4, *CHUNK) * 1.2 - 0.6
    executed = (base + 0.3 * torch.randn_like(base)).clamp(-1, 1)  # an explored chunk, away from base and actor
    agent.critics = PeakedCritic(executed.flatten(1))
    agent.actor_update(batch_with_base(base) | {"chunk": executed})
    gap = (seen["target"][:, 0] - executed.flatten(1)).abs().max().item()
    assert gap == 0.0 if data_candidate else gap > 0.05


def test_elites_may_count_the_executed_chunk_among_the_ranked_candidates():
    small = dict(bottleneck_dim=4, hidden=(16, 16), num_critics=3, candidates=2)
    assert ResidualAgent(EMBED, CHUNK, StageIIConfig(**small, elites=4, parl_data_candidate=True)).config.elites == 4
    with pytest.raises(MidasError, match="executed chunk"):
        ResidualAgent(EMBED, CHUNK, StageIIConfig(**small, elites=5, parl_data_candidate=True))


def test_best_refined_picks_the_highest_q_elite_per_state():
    refined = torch.arange(2 * 3 * 4, dtype=torch.float32).view(2, 3, 4)
    q_after = torch.tensor([[0.1, 0.9, 0.5], [2.0, -1.0, 1.0]])
    best = best_refined(refined, q_after)
    assert best.shape == (2, 1, 4)
    torch.testing.assert_close(best[0, 0], refined[0, 1])
    torch.testing.assert_close(best[1, 0], refined[1, 0])


@pytest.mark.parametrize("target_kind", ["best", "elites"])
def test_distillation_target_is_the_best_refined_elite_or_all_of_them(target_kind, monkeypatch):
    torch.manual_seed(0)
    agent = tiny_agent(distillation_target=target_kind, parl_base_candidate=False)
    seen = {}

    def spy(actor, embedding, base_chunk, refined, kind="mse", learn_std=False):
        seen["target"] = refined
        return distillation_loss(actor, embedding, base_chunk, refined, kind, learn_std)

    monkeypatch.setattr("midas.algos.residual.distillation_loss", spy)
    agent.actor_update(batch_with_base(torch.rand(4, *CHUNK) * 2 - 1))
    assert seen["target"].shape == ((4, 1, 6) if target_kind == "best" else (4, 3, 6))


@pytest.mark.parametrize("learn_std", [True, False])
def test_sample_mse_trains_the_log_std_and_the_mean_mse_does_not(learn_std):
    torch.manual_seed(0)
    actor = ResidualActor(EMBED, 6, bottleneck_dim=8, hidden=(32, 32, 32), init_std=0.3)
    embedding = torch.randn(32, EMBED)
    base = torch.tanh(torch.randn(32, 6)) * 0.8
    start = actor.distribution(embedding, base)[1].mean().item()
    optimizer = torch.optim.Adam(actor.parameters(), lr=3e-3)
    for _ in range(100):
        loss = warmup_actor_loss(actor, embedding, base, learn_std=learn_std)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    end = actor.distribution(embedding, base)[1].mean().item()
    if learn_std:  # the sample's error includes its spread: the std shrinks toward the deterministic target
        assert end < 0.5 * start
    else:
        assert end == pytest.approx(start)
        assert all(p.grad is None or not p.grad.any() for p in actor.log_std.parameters())


@pytest.mark.parametrize("layer_norm", [True, False])
def test_critics_have_layer_norm_when_on(layer_norm):
    agent = tiny_agent(critic_layer_norm=layer_norm)
    assert agent.critics.layer_norm is layer_norm
    assert len(agent.critics.norm_scales) == (2 if layer_norm else 0)
    assert agent.target_critics.layer_norm is layer_norm


def test_online_acting_is_the_mean_plus_exploration_noise_and_evaluation_has_none():
    torch.manual_seed(0)
    embedding, base = torch.randn(2000, EMBED), (torch.rand(2000, *CHUNK) - 0.5)  # well inside the box
    quiet = tiny_agent(online_action="mean", exploration_std=0.0)
    mean = quiet.actor.mean_action(embedding, base).view(-1, *CHUNK)
    torch.testing.assert_close(quiet.act(embedding, base)[0], mean)
    noisy = tiny_agent(online_action="mean", exploration_std=0.2)
    noisy.actor.load_state_dict(quiet.actor.state_dict())
    spread = (noisy.act(embedding, base)[0] - mean).std().item()
    assert 0.18 < spread < 0.22
    torch.testing.assert_close(noisy.act(embedding, base, deterministic=True)[0], mean)
    sampled = tiny_agent(online_action="sample", exploration_std=0.0)
    sampled.actor.load_state_dict(quiet.actor.state_dict())
    assert not torch.allclose(sampled.act(embedding, base)[0], mean)


def test_chunk_exploration_noise_is_one_offset_held_over_the_chunk():
    torch.manual_seed(0)
    embedding, base = torch.randn(2000, EMBED), (torch.rand(2000, *CHUNK) - 0.5) * 0.5  # far from the box's edges
    held = tiny_agent(online_action="mean", exploration_std=0.1, exploration_noise="chunk", actor_init_std=1e-3)
    offset = held.act(embedding, base)[0] - held.actor.mean_action(embedding, base).view(-1, *CHUNK)
    torch.testing.assert_close(offset, offset[:, :1].expand_as(offset))  # the same offset at every step
    assert 0.09 < offset[:, 0].std().item() < 0.11
    step = tiny_agent(online_action="mean", exploration_std=0.1, actor_init_std=1e-3)
    step.actor.load_state_dict(held.actor.state_dict())
    jitter = step.act(embedding, base)[0] - step.actor.mean_action(embedding, base).view(-1, *CHUNK)
    assert (jitter[:, 1:] - jitter[:, :1]).abs().mean() > 0.05  # per step: the offsets differ


def test_exploration_noise_stays_inside_the_trust_region():
    torch.manual_seed(0)
    agent = tiny_agent(exploration_std=0.5, trust_region=0.2)
    embedding, base = torch.randn(500, EMBED), torch.rand(500, *CHUNK) - 0.5
    gap = (agent.act(embedding, base)[0] - base).abs()
    assert gap[..., :-1].max() <= 0.2 + 1e-6  # arm values capped; the gripper (last value) is free
    assert gap[..., -1].max() > 0.2


@pytest.mark.parametrize("field,value", [("distillation_target", "worst"), ("online_action", "greedy"),
                                         ("exploration_std", -0.1), ("parl_ascent", "adam"),
                                         ("exploration_noise", "pink")])
def test_bad_release_option_values_are_refused(field, value):
    with pytest.raises(MidasError, match=f"stage2.{field}"):
        tiny_agent(**{field: value})


@pytest.mark.parametrize("target", ["executed", "base"])
def test_warmup_actor_target_decides_what_the_actor_learns_on_demonstrations(target):
    """On a demo transition the executed chunk (the demo's) differs from a_base: "executed" fits the demo's chunk,
    "base" the base chunk."""
    torch.manual_seed(0)
    agent = tiny_agent(warmup_actor_target=target, learn_std=False, actor_lr=3e-3)
    base = torch.rand(8, *CHUNK) * 1.2 - 0.6
    demo = (base + 0.3 * torch.sign(torch.randn(8, *CHUNK))).clamp(-0.9, 0.9)
    batch = batch_with_base(base) | {"chunk": demo}
    for _ in range(400):
        agent.warmup_actor_update(batch)
    with torch.no_grad():
        fitted = agent.actor.mean_action(batch["embedding"], base)
    wanted, other = (demo, base) if target == "executed" else (base, demo)
    assert (fitted - wanted.flatten(1)).abs().mean() < 0.05
    assert (fitted - other.flatten(1)).abs().mean() > 0.2


def test_demo_warmup_and_warmup_target_are_checked():
    with pytest.raises(MidasError, match="warmup_actor_target"):
        tiny_agent(warmup_actor_target="demo")
    with pytest.raises(MidasError, match="demo_warmup_passes"):
        tiny_agent(demo_warmup_passes=-1)


def test_paper_text_reading_undoes_every_release_choice_of_the_paper_preset():
    """The bench's midas-paper-text column sets each release choice back to the text's value."""
    from midas.bench import PAPER_TEXT_READING
    from midas.config import apply_overrides

    paper = get_preset("paper").stage2
    text = apply_overrides(get_preset("paper"), list(PAPER_TEXT_READING)).stage2
    assert paper.warmup_actor_target == "executed" and paper.demo_warmup_passes == 10
    assert text.warmup_actor_target == "base" and text.demo_warmup_passes == 0
    assert not text.critic_layer_norm and not text.parl_base_candidate and not text.learn_std
    assert text.distillation_target == "elites" and text.online_action == "sample"


@pytest.mark.parametrize("noise", [0.0, 0.1])
def test_parl_candidate_noise_spreads_the_candidates_of_a_collapsed_actor(noise, monkeypatch):
    import midas.algos.residual as residual

    seen = {}

    def capture(critics, embedding, candidates, *args, **kwargs):
        seen["candidates"] = candidates
        return refine(critics, embedding, candidates, *args, **kwargs)

    refine = residual.refine_elites
    monkeypatch.setattr(residual, "refine_elites", capture)
    torch.manual_seed(0)
    agent = tiny_agent(parl_candidate_noise_std=noise, actor_init_std=1e-3, parl_base_candidate=False)
    base = torch.rand(4, *CHUNK) * 1.2 - 0.6
    agent.actor_update(batch_with_base(base) | {"chunk": base})
    spread = seen["candidates"].std(dim=1).mean().item()  # across the N candidates of a state
    assert spread < 0.01 if noise == 0 else 0.07 < spread < 0.13
    assert seen["candidates"].abs().max() <= 1.0
    if noise:  # "chunk": each candidate's offset from the actor's chunk is the same at every step
        torch.manual_seed(0)
        held = tiny_agent(parl_candidate_noise_std=noise, actor_init_std=1e-3, parl_base_candidate=False,
                          exploration_noise="chunk")
        held.actor.load_state_dict(agent.actor.state_dict())
        data = batch_with_base(base) | {"chunk": base}
        mean = held.actor.mean_action(data["embedding"], base)[:, None].detach()  # before the update moves it
        held.actor_update(data)
        offset = (seen["candidates"] - mean).view(4, -1, *CHUNK)
        inside = seen["candidates"].view_as(offset).abs().amax(dim=(2, 3)) < 1.0  # unclipped candidates
        assert inside.any()
        steps = offset[inside]
        assert 0.07 < steps[:, 0].std() < 0.13  # the noise is there ...
        assert (steps - steps[:, :1]).abs().max() < 0.04  # ... and held: the actor's own spread; per step ~0.14 std


def test_proprio_state_joins_the_learners_state_after_the_bottleneck():
    """With proprio_state the embedding carries the hand position and gripper opening at its end; the actor's and the
    critics' bottlenecks leave those values as they are, so the Q values depend on them directly."""
    from midas.algos.algorithms import make_agent, proprio_dim
    from midas.config import apply_overrides
    from midas.rl.networks import Bottleneck

    bottleneck = Bottleneck(10, 6, passthrough=4)
    x = torch.randn(3, 10)
    out = bottleneck(x)
    assert out.shape == (3, 10) and torch.equal(out[:, -4:], x[:, -4:])
    assert bottleneck.linear.in_features == 6  # the projection sees the embedding only
    config = apply_overrides(get_preset("cpu"), ["stage2.proprio_state=true"])
    assert proprio_dim(config) == 4
    for algorithm in ("midas", "dice-rl", "dsrl"):
        agent = make_agent(apply_overrides(config, [f"stage2.algorithm={algorithm}"]), EMBED, CHUNK)
        state = torch.randn(2, EMBED + 4)
        moved = state.clone()
        moved[:, -4:] += 0.5
        chunk = torch.zeros(2, 1, CHUNK[0] * CHUNK[1])
        context = torch.zeros(2, CHUNK[0] * CHUNK[1]) if algorithm == "dice-rl" else None
        with torch.no_grad():
            assert not torch.allclose(agent.critics(state, chunk, context), agent.critics(moved, chunk, context))


@pytest.mark.parametrize("source", ["mixed", "success"])
def test_warmup_actor_source_decides_which_batches_the_offline_warmup_actor_sees(source, tiny_base, door_unlock_demo,
                                                                                tmp_path):
    """The offline warmup's actor batches come from B_succ alone with "success" (as DICE-RL's), success-balanced
    batches otherwise; the critics' batches stay mixed either way."""
    from tests.test_stage2 import make_run, tiny_config

    run = make_run(tiny_base, door_unlock_demo, tmp_path / "run", tiny_config(warmup_actor_source=source))
    run.replay.main.add({k: v[:4] for k, v in run.replay.success.sample(8, run.rng).items()})  # a small B_warm
    drawn = []
    batch = run._batch
    run._batch = lambda where="mixed": drawn.append(where) or batch(where)
    actor_update = run.agent.warmup_actor_update
    rows_from_success = []
    run.agent.warmup_actor_update = lambda b: rows_from_success.append(b["from_success"].mean().item()) or actor_update(b)
    run._warmup("warmup", 2, 1, "mixed", run.agent.warmup_actor_source, "warmup")
    assert drawn == ["mixed", source] * 2
    assert (min(rows_from_success) == 1.0) == (source == "success")
    with pytest.raises(MidasError, match="stage2.warmup_actor_source"):
        tiny_agent(warmup_actor_source="demos")


class SplitCritic(nn.Module):
    """Three critics that agree on chunk 0 (Q = -1 each) and disagree on chunk 1 (Q = 3, -2, 2: mean 1, std 2.6)."""

    num_critics = 3

    def state_features(self, embedding, context=None):
        return embedding

    def q_from_features(self, features, chunk):
        agreed = torch.full(chunk.shape[:2], -1.0)
        split = torch.tensor([3.0, -2.0, 2.0])[:, None, None].expand(3, *chunk.shape[:2])
        first = chunk[..., 0] > 0  # chunk 1 is the one with a positive first value
        return torch.where(first[None], split, agreed[None].expand(3, -1, -1))


@pytest.mark.parametrize("pessimism, chosen", [(0.0, 1), (1.0, 0)])
def test_parl_value_pessimism_ranks_by_the_ensembles_lower_bound(pessimism, chosen):
    candidates = torch.stack([torch.full((4,), -0.5), torch.full((4,), 0.5)])[None]  # [B=1, K=2, A'=4]
    refined, q_before, q_after = refine_elites(SplitCritic(), torch.zeros(1, 2), candidates, 1, 0, 1e-3,
                                               pessimism=pessimism)
    assert torch.equal(refined[0, 0], candidates[0, chosen])
    expected = 1.0 - pessimism * torch.tensor([3.0, -2.0, 2.0]).std().item() if chosen == 1 else -1.0
    assert q_after.item() == pytest.approx(expected)
    assert torch.equal(best_refined(refined, q_after)[0, 0], candidates[0, chosen])


def test_parl_value_pessimism_must_not_be_negative():
    with pytest.raises(MidasError, match="stage2.parl_value_pessimism is -1"):
        tiny_agent(parl_value_pessimism=-1.0)


@pytest.mark.parametrize("mc_return, toward", [(0.0, "peak"), (-10.0, "base")])
def test_qgrad_extraction_climbs_q_unless_the_filter_anchors_it_to_the_base(mc_return, toward):
    """The "qgrad" diagnostic: with the anchor off (the actor beats the base and its value is not above MC + eps) the
    actor's mean climbs the critics to their peak; with it on and a heavy weight it stays by the base chunk."""
    torch.manual_seed(0)
    agent = tiny_agent(policy_extraction="qgrad", qgrad_penalty_weight=10.0, actor_lr=1e-2)
    base = torch.full((8, *CHUNK), -0.5)
    peak = torch.full((8, CHUNK[0] * CHUNK[1]), 0.5)
    agent.critics = PeakedCritic(peak)
    batch = {**batch_with_base(base), "mc_return": torch.full((8,), mc_return)}
    start = agent.actor.mean_action(batch["embedding"], base)
    for _ in range(150):
        metrics = agent.actor_update(batch)
    assert metrics["penalty_on"] == (1.0 if toward == "base" else 0.0)
    mean = agent.actor.mean_action(batch["embedding"], base)
    to_peak, to_base = (mean - peak).abs().mean(), (mean - base.flatten(1)).abs().mean()
    if toward == "peak":
        assert to_peak < 0.5 * (start - peak).abs().mean()
    else:  # the optimum of -Q + 10 ||a - a_base||^2 lies at (peak + 10 base) / 11
        assert to_base < 0.2 < to_peak


def test_policy_extraction_must_name_a_known_update():
    with pytest.raises(MidasError, match="stage2.policy_extraction is 'sac'"):
        tiny_agent(policy_extraction="sac")
