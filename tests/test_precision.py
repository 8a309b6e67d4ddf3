"""stage2.precision="bf16" against the float32 reference: Q values, refined elites and a short TD run agree."""

import dataclasses
import shutil
import warnings
from copy import deepcopy

import pytest
import torch

from midas.algos.dice_rl import DiceRLAgent
from midas.algos.residual import ResidualAgent
from midas.config import DiceRLConfig, StageIIConfig
from midas.errors import MidasError
from midas.rl import losses
from midas.rl.losses import critic_loss, matmul_precision, mean_q_function, refine_elites
from midas.rl.networks import CriticEnsemble

EMBED, VALUES = 32, 40  # a chunk of 10 x 4, as Meta-World's
CHUNK_SHAPE = (10, 4)


def paper_sized_critics(seed: int = 0) -> CriticEnsemble:
    torch.manual_seed(seed)
    return CriticEnsemble(EMBED, VALUES, num_critics=10, bottleneck_dim=200, hidden=(512, 512, 512), layer_norm=True)


def test_hoisted_state_features_give_the_same_q_as_the_full_forward():
    critics = paper_sized_critics()
    embedding, chunks = torch.randn(8, EMBED), torch.rand(8, 5, VALUES) * 2 - 1
    with torch.no_grad():
        state = critics.bottleneck(embedding)[:, None].expand(8, 5, -1)
        x = torch.cat([state, chunks], dim=-1).reshape(1, 40, -1).expand(10, -1, -1)
        first = torch.baddbmm(critics.biases[0], x, critics.weights[0]).view(10, 8, 5, -1)
        hoisted = critics.state_features(embedding)[:, :, None] + torch.einsum(
            "bka,jah->jbkh", chunks, critics.weights[0][:, -VALUES:])
    torch.testing.assert_close(hoisted, first, atol=1e-5, rtol=1e-5)


def test_bf16_q_values_agree_with_fp32():
    critics = paper_sized_critics()
    embedding, chunks = torch.randn(64, EMBED), torch.rand(64, 17, VALUES) * 2 - 1
    with torch.no_grad():
        reference = critics(embedding, chunks)
        with matmul_precision("bf16"):
            fast = critics(embedding, chunks).float()
    # bfloat16 keeps 8 bits of mantissa (~0.4 % per rounding); through 4 layers the error stays a few % of Q's scale
    assert (fast - reference).abs().max() <= 0.1 * reference.abs().mean()


def test_bf16_refined_elites_agree_with_fp32():
    critics = paper_sized_critics()
    embedding, candidates = torch.randn(64, EMBED), torch.rand(64, 1, VALUES) * 1.6 - 0.8
    # one candidate per state, so both paths refine the same chunk; a large step makes the ascent move it
    reference, _, q_reference = refine_elites(critics, embedding, candidates, 1, 10, 0.1)
    fast, _, q_fast = refine_elites(critics, embedding, candidates, 1, 10, 0.1, precision="bf16")
    moved = (reference - candidates).abs().max()
    assert moved > 0.01  # the comparison means something
    assert (fast - reference).abs().max() <= 0.1 * moved
    assert (q_fast - q_reference).abs().max() <= 0.1 * q_reference.abs().mean()


def test_bf16_td_loss_curve_stays_close_to_fp32():
    config = dataclasses.replace(StageIIConfig(), hidden=(256, 256, 256), num_critics=4)
    batches = []
    generator = torch.Generator().manual_seed(0)
    for _ in range(40):
        batches.append({"embedding": torch.randn(32, EMBED, generator=generator),
                        "next_embedding": torch.randn(32, EMBED, generator=generator),
                        "chunk": torch.rand(32, 10, 4, generator=generator) * 2 - 1,
                        "base_chunk": torch.rand(32, 10, 4, generator=generator) * 2 - 1,
                        "next_base_chunk": torch.rand(32, 10, 4, generator=generator) * 2 - 1,
                        "reward": -torch.ones(32), "discount": torch.full((32,), 0.999 ** 10),
                        "terminal": (torch.rand(32, generator=generator) < 0.1).float()})
    curves = {}
    for precision in ("fp32", "bf16"):
        torch.manual_seed(1)
        agent = ResidualAgent(EMBED, (10, 4), dataclasses.replace(config, precision=precision))
        curves[precision] = torch.tensor([agent.critic_update(b)["critic_loss"] for b in batches])
    assert curves["fp32"][-1] < 0.8 * curves["fp32"][0]  # the critics learn
    assert not torch.equal(curves["bf16"], curves["fp32"])  # bf16 did run
    relative = (curves["bf16"] - curves["fp32"]).abs() / curves["fp32"]
    assert relative.max() < 0.05


def test_bf16_keeps_q_values_near_minus_100_apart():
    """bf16 has 8 significant bits: Q ~ -98 would round to steps of 0.5, coarser than the differences PA-RL ranks.
    The output layer runs in float32, so bf16 Q values follow fp32's to the hidden layers' rounding."""
    critics = paper_sized_critics()
    with torch.no_grad():
        critics.biases[-1].fill_(-97.3)
        embedding, chunks = torch.randn(32, EMBED), torch.rand(32, 4, VALUES) * 2 - 1
        reference = critics(embedding, chunks)
        with matmul_precision("bf16"):
            fast = critics(embedding, chunks)
    assert fast.dtype == torch.float32
    spread = (reference - reference.mean(dim=2, keepdim=True)).abs().mean()  # how far a state's candidates differ
    assert (fast - reference).abs().mean() < 0.1 * spread


def test_unknown_precision_is_refused():
    with pytest.raises(MidasError, match="stage2.precision"):
        ResidualAgent(EMBED, (10, 4), dataclasses.replace(StageIIConfig(), precision="fp8"))
    with pytest.raises(MidasError, match="dice_rl.precision"):
        DiceRLAgent(EMBED, (10, 4), dataclasses.replace(DiceRLConfig(), precision="fp8"))


@pytest.mark.parametrize("fast_bf16", [True, False])
def test_auto_precision_uses_bf16_only_where_the_cpu_has_it(fast_bf16, monkeypatch):
    monkeypatch.setattr(losses, "cpu_has_fast_bf16", lambda: fast_bf16)
    assert losses.resolved_precision("auto") == ("bf16" if fast_bf16 else "fp32")
    assert (losses.resolved_precision("fp32"), losses.resolved_precision("bf16")) == ("fp32", "bf16")
    layer = torch.nn.Linear(8, 8)
    with matmul_precision("auto"):
        out = layer(torch.randn(2, 8))
    assert out.dtype == (torch.bfloat16 if fast_bf16 else torch.float32)
    with pytest.raises(ValueError, match="fp8"):
        losses.resolved_precision("fp8")


def test_cpu_preset_picks_bf16_by_the_cpu_and_the_paper_preset_stays_fp32():
    from midas.config import get_preset
    assert get_preset("cpu").stage2.precision == "auto"
    assert get_preset("paper").stage2.precision == "fp32"
    ResidualAgent(EMBED, (10, 4), dataclasses.replace(StageIIConfig(), precision="auto"))  # accepted


def test_dice_rl_bf16_updates_agree_with_fp32():
    """DICE-RL's fast path: the TD loss curve, the anchor filter's inputs and the actor objective stay close."""
    config = dataclasses.replace(DiceRLConfig(), hidden=(256, 256, 256), num_critics=4, action_samples=4)
    generator = torch.Generator().manual_seed(0)
    batches = [{"embedding": torch.randn(32, EMBED, generator=generator),
                "next_embedding": torch.randn(32, EMBED, generator=generator),
                "chunk": torch.rand(32, 10, 4, generator=generator) * 2 - 1,
                "base_chunk": torch.rand(32, 10, 4, generator=generator) * 2 - 1,
                "next_base_chunk": torch.rand(32, 10, 4, generator=generator) * 2 - 1,
                "reward": -torch.ones(32), "discount": torch.full((32,), 0.999 ** 10),
                "terminal": (torch.rand(32, generator=generator) < 0.1).float(),
                "mc_return": -10 * torch.rand(32, generator=generator)} for _ in range(30)]
    curves, actor_q, masks = {}, {}, {}
    for precision in ("fp32", "bf16"):
        torch.manual_seed(1)
        agent = DiceRLAgent(EMBED, (10, 4), dataclasses.replace(config, precision=precision))
        curves[precision] = torch.tensor([agent.critic_update(b)["critic_loss"] for b in batches])
        masks[precision] = agent.penalty_mask(batches[0])
        torch.manual_seed(2)  # the same residual samples in both
        actor_q[precision] = agent.actor_update(batches[0])["actor_q"]
    assert curves["fp32"][-1] < 0.8 * curves["fp32"][0]  # the critics learn
    assert not torch.equal(curves["bf16"], curves["fp32"])  # bf16 did run
    assert ((curves["bf16"] - curves["fp32"]).abs() / curves["fp32"]).max() < 0.05
    assert (masks["bf16"] != masks["fp32"]).float().mean() <= 0.1  # the anchor filter decides (nearly) alike
    assert abs(actor_q["bf16"] - actor_q["fp32"]) < 0.05 * abs(actor_q["fp32"])


def small_critics(seed: int = 0) -> CriticEnsemble:
    torch.manual_seed(seed)
    return CriticEnsemble(EMBED, VALUES, num_critics=3, bottleneck_dim=16, hidden=(32, 32), layer_norm=True)


@pytest.mark.skipif(shutil.which("g++") is None, reason="torch.compile's CPU backend needs a C++ compiler")
@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_compiled_ascent_agrees_with_the_fp32_reference(precision):
    critics = small_critics()
    # one candidate per state, so that every path refines the same chunk
    embedding, candidates = torch.randn(16, EMBED), torch.rand(16, 1, VALUES) * 1.6 - 0.8
    reference = refine_elites(critics, embedding, candidates, 1, 5, 0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # a silent fallback to eager would make this test vacuous
        compiled = refine_elites(critics, embedding, candidates, 1, 5, 0.5, precision=precision, compiled=True)
    moved = (reference[0] - candidates).abs().max()
    assert moved > 0.01  # the ascent moved the elites, so the comparison means something
    if precision == "fp32":  # inductor only reorders float sums
        for fast, slow in zip(compiled, reference):  # refined elites, Q before, Q after
            torch.testing.assert_close(fast, slow, atol=1e-4, rtol=1e-4)
    else:  # as the eager bf16 path (test_bf16_refined_elites_agree_with_fp32)
        assert (compiled[0] - reference[0]).abs().mean() <= 0.05 * moved
        assert (compiled[2] - reference[2]).abs().max() <= 0.1 * reference[2].abs().mean()


@pytest.mark.skipif(shutil.which("g++") is None, reason="torch.compile's CPU backend needs a C++ compiler")
def test_compiled_critic_loss_and_its_gradients_agree_with_eager():
    critics = small_critics()
    embedding, chunk, target = torch.randn(16, EMBED), torch.rand(16, *CHUNK_SHAPE) * 2 - 1, -10 * torch.rand(16)
    results = {}
    for compiled in (False, True):
        critics.zero_grad()
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)  # no silent fallback to eager
            loss = critic_loss(critics, embedding, chunk, target, compiled=compiled)
        loss.backward()
        results[compiled] = (loss.detach(), [p.grad.clone() for p in critics.parameters()])
    torch.testing.assert_close(results[True][0], results[False][0], atol=1e-4, rtol=1e-4)
    assert results[False][0] > 1.0  # a real TD error, so the gradients mean something
    for fast, eager in zip(results[True][1], results[False][1]):
        torch.testing.assert_close(fast, eager, atol=1e-4, rtol=1e-3)


def test_failed_compilation_warns_and_runs_eagerly(monkeypatch):
    def broken_compile(function, **_):
        def fails(*args):
            raise RuntimeError("no C++ compiler")
        return fails

    monkeypatch.setattr(torch, "compile", broken_compile)
    monkeypatch.setitem(losses._WARNED, "compile", False)  # the warning comes once per process
    critics = small_critics()
    embedding, candidates = torch.randn(4, EMBED), torch.rand(4, 3, VALUES) * 2 - 1
    with pytest.warns(RuntimeWarning, match="torch.compile failed"):
        fallback = refine_elites(critics, embedding, candidates, 2, 3, 0.1, compiled=True)
    for fast, reference in zip(fallback, refine_elites(critics, embedding, candidates, 2, 3, 0.1)):
        torch.testing.assert_close(fast, reference)


def test_a_copied_ensemble_gets_its_own_compiled_forward(monkeypatch):
    monkeypatch.setattr(torch, "compile", lambda function, **_: function)
    critics = small_critics()
    copy = deepcopy(critics)
    assert mean_q_function(critics, compiled=True) is mean_q_function(critics, compiled=True)
    assert mean_q_function(copy, compiled=True) is not mean_q_function(critics, compiled=True)
    with torch.no_grad():
        copy.weights[-1].add_(1.0)  # the copy's function must read the copy's weights
        features, chunks = copy.state_features(torch.randn(2, EMBED)), torch.zeros(2, 1, VALUES)
        torch.testing.assert_close(mean_q_function(copy, compiled=True)(features, chunks),
                                   copy.q_from_features(features, chunks).mean(0))
