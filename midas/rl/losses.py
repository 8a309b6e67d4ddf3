"""Stage II losses and PA-RL policy extraction (paper section "MiDAS", Algorithm 1, appendix "Implementation Details").

Shapes: B states, K candidates per state, J critics, A' = C * A flattened chunk values.
"""

from __future__ import annotations

import warnings
import weakref

import torch
import torch.nn.functional as F

from midas.provenance import cpu_has_fast_bf16
from midas.rl.networks import CriticEnsemble, ResidualActor


TARGET_REDUCTIONS = ("mean", "min")


def anchor_mask(q_current: torch.Tensor, q_base: torch.Tensor, mc_return: torch.Tensor,
                threshold: float) -> torch.Tensor:
    """DICE-RL's filter: 1.0 where the anchor to the base chunk applies, 0.0 exactly where Q(s, a_cur) >= Q(s, a_base)
    and Q(s, a_cur) - MC <= threshold (the current action improves on the base and its value is not over-estimated)."""
    off = (q_current >= q_base) & (q_current - mc_return <= threshold)
    return (~off).float()


def anchored_q_loss(q: torch.Tensor, distance: torch.Tensor, mask: torch.Tensor, penalty_weight: float) -> torch.Tensor:
    """DICE-RL's TD3+BC-style actor loss: -mean Q over K reparameterised chunks per state (their values ``q`` [B, K],
    the critics frozen), plus ``penalty_weight`` x ``distance`` [B] (the chunks' mean squared distance to the base
    chunk) on the states where ``mask`` [B] is 1."""
    return -q.mean() + (mask * penalty_weight * distance).mean()


def td_target(reward: torch.Tensor, discount: torch.Tensor, terminal: torch.Tensor,
              next_q: torch.Tensor, reduction: str = "mean") -> torch.Tensor:
    """Eq. (TD): y = r + gamma^steps (1 - terminal) mean_j Qbar_j(s', a').

    ``next_q`` is [J, B] (the target ensemble at the next state and the current policy's next chunk); the ensemble is
    reduced by its mean (PARL table: "critic ensemble reduction: mean"), or by its min (a pessimistic variant).
    ``terminal`` is 1 only on success, so a time-limit truncation still bootstraps; ``discount`` is
    gamma ** (primitive steps of the chunk).
    """
    if reduction not in TARGET_REDUCTIONS:
        raise ValueError(f"Unknown ensemble reduction {reduction!r}: expected one of {TARGET_REDUCTIONS}.")
    next_value = next_q.mean(dim=0) if reduction == "mean" else next_q.min(dim=0).values
    return reward + discount * (1.0 - terminal) * next_value


def critic_loss(critics: CriticEnsemble, embedding: torch.Tensor, chunk: torch.Tensor,
                target: torch.Tensor, context: torch.Tensor | None = None, precision: str = "fp32",
                compiled: bool = False) -> torch.Tensor:
    """Sum over the J critics of the mean squared TD error (each critic regresses the same target); the forward's
    matmuls in ``precision``, the loss in float32; with ``compiled`` the forward (and so its backward) is compiled."""
    q = ensemble_q_function(critics, precision, compiled)(embedding, chunk.flatten(1)[:, None], context)[..., 0]
    return F.mse_loss(q, target.detach()[None].expand_as(q), reduction="none").mean(dim=1).sum()  # q: [J, B]


def warmup_actor_loss(actor: ResidualActor, embedding: torch.Tensor, base_chunk: torch.Tensor,
                      learn_std: bool = False, target: torch.Tensor | None = None) -> torch.Tensor:
    """Eq. (warmup): || a - clip(target, -1, 1) ||^2, the target the base chunk unless given (the release fits the
    executed chunk, which is the demonstration's on demos).

    ``a`` is the mean chunk tanh(mu(s, a_base)), or with ``learn_std`` a reparameterised sample of the actor, so that
    the log-std head is trained too (and the spread shrinks toward the target's).
    """
    target = (base_chunk if target is None else target).flatten(1).clamp(-1.0, 1.0)
    return F.mse_loss(actor_chunk(actor, embedding, base_chunk, learn_std), target)


def actor_chunk(actor: ResidualActor, embedding: torch.Tensor, base_chunk: torch.Tensor,
                sample: bool) -> torch.Tensor:
    """The chunk [B, A'] that the actor's regressions fit: its mean, or one reparameterised sample."""
    if sample:
        return actor.sample(embedding, base_chunk, 1)[:, 0]
    return actor.mean_action(embedding, base_chunk)


def best_refined(refined: torch.Tensor, q_after: torch.Tensor) -> torch.Tensor:
    """The single refined elite with the highest mean Q per state, [B, 1, A'] (the release's distillation target)."""
    best = q_after.argmax(dim=1)
    return refined[torch.arange(refined.shape[0]), best][:, None]


PRECISIONS = ("fp32", "bf16", "auto")


def resolved_precision(precision: str) -> str:
    """"fp32" or "bf16": ``precision`` itself, or for "auto" bf16 where :func:`cpu_has_fast_bf16` and fp32 elsewhere."""
    if precision not in PRECISIONS:
        raise ValueError(f"Unknown precision {precision!r}: expected one of {PRECISIONS}.")
    if precision == "auto":
        return "bf16" if cpu_has_fast_bf16() else "fp32"
    return precision


def matmul_precision(precision: str):
    """A context in which the critics' matmuls run in bfloat16 ("bf16": AMX / AVX-512 BF16 on CPUs that have them,
    tensor cores on GPUs), as they are ("fp32"), or in bf16 only where the CPU has it ("auto"). Weights, losses,
    targets and actions stay float32."""
    return torch.autocast("cpu", dtype=torch.bfloat16, enabled=resolved_precision(precision) == "bf16")


def ensemble_q_function(critics: CriticEnsemble, precision: str = "fp32", compiled: bool = False):
    """``q(embedding [B, D], chunks [B, K, A'], context) -> [J, B, K]``: every critic's Q in float32, the matmuls in
    ``precision``; the full forward of the TD update (``critic_loss``, the TD target), compiled once per ensemble and
    precision with ``compiled`` (as :func:`mean_q_function`)."""
    module = weakref.ref(critics)  # weakly, so that the cache below does not keep the ensemble alive
    precision = resolved_precision(precision)  # here, not inside the function torch.compile traces

    def q(embedding: torch.Tensor, chunks: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        with matmul_precision(precision):
            return module()(embedding, chunks, context).float()

    return _cached(critics, ("ensemble_q", precision), q) if compiled else q


def mean_q_function(critics: CriticEnsemble, precision: str = "fp32", compiled: bool = False,
                    pessimism: float = 0.0):
    """``mean_q(features [J, B, H], chunks [B, K, A']) -> [B, K]``: the ensemble's mean Q in float32, its matmuls in
    ``precision``; with ``pessimism`` k > 0 the lower bound mean_j Q_j - k std_j Q_j (the critics' disagreement
    counted against a chunk). With ``compiled`` the function is ``torch.compile``d once per ensemble, precision and
    pessimism: inductor fuses the LayerNorms, ReLUs and bf16 casts, which take most of the eager ascent's time
    (results/stage2/update_cost_fast.md).
    Where compilation fails (no C++ compiler, an unsupported platform) it warns once and runs eagerly."""
    module = weakref.ref(critics)
    precision = resolved_precision(precision)

    def mean_q(features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        with matmul_precision(precision):
            q = module().q_from_features(features, actions).float()
        if pessimism:
            return q.mean(dim=0) - pessimism * q.std(dim=0)
        return q.mean(dim=0)

    return _cached(critics, ("mean_q", precision, pessimism), mean_q) if compiled else mean_q


def _cached(critics: CriticEnsemble, key: tuple, function):
    """The compiled ``function`` for this ensemble object and key, compiled on first use; per object, so that a deep
    copy (the target critics) does not share the original's closure."""
    cache = _COMPILED.setdefault(critics, {})
    if key not in cache:
        cache[key] = _compiled_or_eager(function)
    return cache[key]


_COMPILED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


_WARNED = {"compile": False}  # one warning per process, however many functions fall back


def _compiled_or_eager(function):
    compiled = torch.compile(function, dynamic=False)
    state = {"eager": False}

    def call(*args):
        if not state["eager"]:
            try:
                return compiled(*args)
            except Exception as error:  # noqa: BLE001 (whatever inductor raises, eager gives the same numbers)
                state["eager"] = True
                if not _WARNED["compile"]:
                    _WARNED["compile"] = True
                    reason = (str(error).strip().splitlines() or [""])[0]
                    warnings.warn(f"torch.compile failed ({type(error).__name__}: {reason}); the critics' forward"
                                  " runs eagerly (set stage2.compile=false, or dice_rl.compile=false, to skip the"
                                  " attempt).", RuntimeWarning, stacklevel=2)
        return function(*args)

    return call


def refine_elites(critics: CriticEnsemble, embedding: torch.Tensor, candidates: torch.Tensor, elites: int,
                  steps: int, step_size: float, low: torch.Tensor | None = None,
                  high: torch.Tensor | None = None, precision: str = "fp32", ascent: str = "gradient",
                  context: torch.Tensor | None = None, compiled: bool = False, pessimism: float = 0.0,
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """PA-RL's action optimisation: keep the top-M of the K candidates by mean ensemble Q, then ``steps`` of
    gradient ascent on the mean Q, kept inside the action box [-1, 1] or inside [low, high] (tensors broadcastable to
    [B, M, A']: a trust region around the base chunk). With ``pessimism`` k > 0, the ranking, the ascent and the
    returned scores use mean_j Q_j - k std_j Q_j instead of the mean. ``context`` is the critics' extra state input,
    if they take one (DICE-RL's: the base chunk).

    ``ascent="gradient"``: a <- a + step_size * grad_a Q (eq. parl_refine). ``"normalized"``: each chunk moves
    ``step_size`` in L2 along its gradient's direction, a <- a + step_size * g / ||g||, whatever Q's scale.

    The critics' state features are computed once and shared by the ranking, every ascent step and the final
    scoring; with ``precision="bf16"`` their matmuls run in bfloat16 while the actions and their updates stay float32,
    and with ``compiled`` the action-dependent forward is compiled (:func:`mean_q_function`).
    Returns (refined elites [B, M, A'], their Q before refinement [B, M], after [B, M]).
    """
    mean_q = mean_q_function(critics, precision, compiled, pessimism)
    for p in critics.parameters():
        p.requires_grad_(False)
    try:
        with torch.no_grad():
            with matmul_precision(precision):
                features = critics.state_features(embedding.detach(), context)
            q = mean_q(features, candidates)  # [B, K]
            top = q.topk(elites, dim=1).indices
            actions = candidates.gather(1, top[..., None].expand(-1, -1, candidates.shape[-1])).clone()
            q_before = q.gather(1, top)
        for _ in range(steps):
            actions.requires_grad_(True)
            (grad,) = torch.autograd.grad(mean_q(features, actions).sum(), actions)
            grad = grad.float()
            if ascent == "normalized":
                grad = grad / grad.norm(dim=-1, keepdim=True).clamp(min=1e-12)
            actions = (actions.detach() + step_size * grad).clamp(-1.0 if low is None else low,
                                                                  1.0 if high is None else high)
        with torch.no_grad():
            q_after = mean_q(features, actions)
    finally:
        for p in critics.parameters():
            p.requires_grad_(True)
    return actions.detach(), q_before, q_after


ASCENTS = ("gradient", "normalized")
DISTILLATION_LOSSES = ("mse", "nll")


def distillation_loss(actor: ResidualActor, embedding: torch.Tensor, base_chunk: torch.Tensor,
                      refined: torch.Tensor, kind: str = "mse", learn_std: bool = False) -> torch.Tensor:
    """PA-RL distillation toward the refined elites [B, M, A'] (M may be 1: the best elite alone).

    ``mse``: regress the actor's mean chunk tanh(mu), or with ``learn_std`` one reparameterised sample (which trains the
    log-std head too), onto every elite (the appendix: "a distillation loss that regresses toward the refined elite
    actions"). ``nll``: maximise the tanh-Gaussian likelihood of the elites; elites that the ascent pushed onto the box
    edge have atanh near infinity there, which makes this loss and its gradients explode.
    """
    if kind == "mse":
        chunk = actor_chunk(actor, embedding, base_chunk, learn_std)[:, None].expand_as(refined)
        return F.mse_loss(chunk, refined.detach())
    if kind == "nll":
        return -actor.log_prob(embedding, base_chunk, refined.detach()).mean() / refined.shape[-1]
    raise ValueError(f"Unknown distillation loss {kind!r}: expected one of {DISTILLATION_LOSSES}.")
