import pytest
import torch

from midas.rl.losses import critic_loss, distillation_loss, refine_elites, td_target, warmup_actor_loss
from midas.rl.networks import CriticEnsemble, ResidualActor, polyak_update


def test_td_target_bootstraps_through_truncation_but_not_success():
    next_q = torch.tensor([[-10.0, -10.0, -10.0], [-20.0, -20.0, -20.0]])  # J=2 critics, B=3; mean -15
    reward = torch.tensor([-1.0, 0.0, -1.0])
    discount = torch.tensor([0.999**10, 0.999**3, 0.999**5])
    terminal = torch.tensor([0.0, 1.0, 0.0])  # mid-episode, success mid-chunk, time-limit truncation
    y = td_target(reward, discount, terminal, next_q)
    torch.testing.assert_close(y, torch.tensor([-1 - 15 * 0.999**10, 0.0, -1 - 15 * 0.999**5]))


@pytest.mark.parametrize("layer_norm", [False, True])
def test_batched_ensemble_matches_each_member_and_members_differ(layer_norm):
    torch.manual_seed(0)
    critics = CriticEnsemble(embed_dim=8, chunk_values=6, num_critics=3, bottleneck_dim=5, hidden=(7, 7),
                             layer_norm=layer_norm)
    if layer_norm:  # non-trivial per-member affine parameters
        for p in [*critics.norm_scales, *critics.norm_shifts]:
            p.data.normal_()
    embedding, chunk = torch.randn(4, 8), torch.randn(4, 2, 6)
    q = critics(embedding, chunk)
    assert q.shape == (3, 4, 2)
    x = torch.cat([critics.bottleneck(embedding)[:, None].expand(4, 2, 5), chunk], -1)
    for j in range(3):
        h = x
        for i, (w, b) in enumerate(zip(critics.weights, critics.biases)):
            h = h @ w[j] + b[j, 0]
            if i < 2:
                if layer_norm:
                    h = torch.nn.LayerNorm(7, elementwise_affine=False)(h) * critics.norm_scales[i][j, 0] \
                        + critics.norm_shifts[i][j, 0]
                h = torch.relu(h)
        torch.testing.assert_close(q[j], h[..., 0])
    assert not torch.allclose(q[0], q[1])


def test_critic_loss_fits_a_target():
    torch.manual_seed(0)
    critics = CriticEnsemble(8, 6, num_critics=4, bottleneck_dim=5, hidden=(32, 32))
    embedding, chunk, target = torch.randn(16, 8), torch.rand(16, 2, 3) * 2 - 1, torch.randn(16)
    optimizer = torch.optim.Adam(critics.parameters(), lr=1e-2)
    first = critic_loss(critics, embedding, chunk, target).item()
    for _ in range(200):
        loss = critic_loss(critics, embedding, chunk, target)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert loss.item() < 0.05 * first


def test_polyak_update_moves_target_by_tau():
    source, target = CriticEnsemble(4, 2, 2, 3, (5,)), CriticEnsemble(4, 2, 2, 3, (5,))
    before = [p.clone() for p in target.parameters()]
    polyak_update(target, source, 0.05)
    for b, t, s in zip(before, target.parameters(), source.parameters()):
        torch.testing.assert_close(t, 0.95 * b + 0.05 * s)


def test_warmup_makes_the_actor_reproduce_base_chunks():
    torch.manual_seed(0)
    actor = ResidualActor(embed_dim=6, chunk_values=8, bottleneck_dim=16, hidden=(64, 64, 64))
    embedding = torch.randn(32, 6)
    base = torch.tanh(embedding @ torch.randn(6, 8)).view(32, 4, 2) * 0.9  # a base policy's chunks for these states
    optimizer = torch.optim.Adam(actor.parameters(), lr=3e-3)
    for _ in range(400):
        loss = warmup_actor_loss(actor, embedding, base)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    error = (actor.mean_action(embedding, base) - base.flatten(1)).abs().max()
    assert error < 0.1
    # its samples stay near the base chunk: exploration starts around the base proposal
    assert (actor.sample(embedding, base, n=4) - base.flatten(1)[:, None]).abs().mean() < 0.15


@pytest.mark.parametrize("kind", ["mse", "nll"])
def test_refinement_raises_elite_q_and_distillation_moves_the_actor_toward_them(kind):
    torch.manual_seed(0)
    critics = CriticEnsemble(6, 8, num_critics=3, bottleneck_dim=8, hidden=(32, 32))
    actor = ResidualActor(6, 8, bottleneck_dim=8, hidden=(32, 32, 32))
    embedding, base = torch.randn(5, 6), torch.rand(5, 8) * 2 - 1
    candidates = actor.sample(embedding, base, n=16)
    with torch.no_grad():
        all_q = critics(embedding, candidates).mean(0)
    refined, q_before, q_after = refine_elites(critics, embedding, candidates, elites=8, steps=30, step_size=1e-2)
    assert refined.shape == (5, 8, 8) and refined.abs().max() <= 1.0
    torch.testing.assert_close(q_before, all_q.topk(8, dim=1).values)  # the top 8 by mean Q were kept
    assert (q_after > q_before).all()
    assert all(p.requires_grad for p in critics.parameters())
    distance = lambda: (actor.mean_action(embedding, base)[:, None] - refined).pow(2).mean().item()  # noqa: E731
    start = distance()
    optimizer = torch.optim.Adam(actor.parameters(), lr=1e-3)
    for _ in range(50):
        loss = distillation_loss(actor, embedding, base, refined, kind)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert distance() < 0.8 * start


def test_normalized_ascent_moves_each_chunk_by_the_step_length_whatever_the_q_scale():
    """A critic whose action gradient is tiny: the paper's gradient step hardly moves the chunk, the normalized one
    moves every chunk by step_size in L2 per step (inside the box) and still raises its Q."""
    torch.manual_seed(0)
    critics = CriticEnsemble(6, 8, num_critics=3, bottleneck_dim=8, hidden=(32, 32))
    with torch.no_grad():
        critics.weights[-1].mul_(1e-3)  # a flat Q: |grad_a Q| ~ 1e-3 of the default
    embedding, candidates = torch.randn(5, 6), torch.rand(5, 4, 8) * 0.5 - 0.25
    plain, _, _ = refine_elites(critics, embedding, candidates, elites=4, steps=1, step_size=0.05)
    normalized, q_before, q_after = refine_elites(critics, embedding, candidates, elites=4, steps=1, step_size=0.05,
                                                  ascent="normalized")
    with torch.no_grad():
        top = critics(embedding, candidates).mean(0).topk(4, dim=1).indices  # elites come back in Q order
    start = candidates.gather(1, top[..., None].expand(-1, -1, 8))
    moved = (normalized - start).norm(dim=-1)
    torch.testing.assert_close(moved, torch.full_like(moved, 0.05), atol=1e-5, rtol=0)
    assert (q_after > q_before).all()
    assert (plain - start).norm(dim=-1).max() < 1e-3


def test_unknown_distillation_loss_is_refused():
    actor = ResidualActor(6, 8, bottleneck_dim=8, hidden=(32, 32, 32))
    with pytest.raises(ValueError, match="distillation"):
        distillation_loss(actor, torch.randn(2, 6), torch.zeros(2, 8), torch.zeros(2, 3, 8), "l1")


def test_td_target_min_reduction_takes_the_most_pessimistic_critic():
    next_q = torch.tensor([[-10.0, -4.0], [-20.0, -2.0]])  # J=2, B=2
    y = td_target(torch.tensor([-1.0, -1.0]), torch.tensor([1.0, 1.0]), torch.zeros(2), next_q, "min")
    torch.testing.assert_close(y, torch.tensor([-21.0, -5.0]))
    with pytest.raises(ValueError, match="reduction"):
        td_target(torch.zeros(2), torch.ones(2), torch.zeros(2), next_q, "median")


def test_clipped_targets_stay_in_the_feasible_value_range():
    from midas.algos.residual import ResidualAgent
    from midas.config import StageIIConfig

    config = StageIIConfig(bottleneck_dim=4, hidden=(8, 8), num_critics=2, clip_targets=True)
    agent = ResidualAgent(6, (2, 2), config, gamma=0.5)
    with torch.no_grad():
        agent.target_critics.biases[-1].fill_(50.0)  # an absurdly optimistic target critic
    batch = {"embedding": torch.randn(3, 6), "next_embedding": torch.randn(3, 6), "chunk": torch.zeros(3, 2, 2),
             "next_base_chunk": torch.zeros(3, 2, 2), "reward": -torch.ones(3), "discount": torch.full((3,), 0.25),
             "terminal": torch.zeros(3)}
    assert agent.critic_update(batch)["td_target"] == 0.0  # clipped to 0, the largest value; floor is -1/(1-0.25)
    with torch.no_grad():
        agent.target_critics.biases[-1].fill_(-50.0)
    assert agent.critic_update(batch)["td_target"] == pytest.approx(-4 / 3, abs=1e-5)
