"""Configuration dataclasses and the named presets.

Every hyperparameter lives here, once. The ``paper`` preset holds the values of the paper's tables (cited per field);
the ``cpu`` preset is ``paper`` with named overrides for 2 CPU cores, each justified where it is made. Nothing else in
midas hard-codes a hyperparameter.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from midas.errors import MidasError


@dataclass(frozen=True)
class EnvConfig:
    """The chunked MDP (paper appendix "Action chunking")."""

    chunk_size: int = 10
    """C: primitive actions per chunk, executed open-loop (PARL table: action chunk length 10)."""
    max_episode_steps: int = 500
    """Primitive-step limit of an episode; reaching it truncates (paper: horizon of 500 environment steps)."""
    gamma: float = 0.999
    """Per primitive step discount; a chunk of n steps bootstraps with gamma**n (PARL table: 0.999)."""
    family: str = "metaworld"
    """The environment family (benchmark) the tasks belong to, by its registered name (``midas.envs.registry``)."""


@dataclass(frozen=True)
class ReplayConfig:
    """Replay and success buffers (paper appendix "Success Buffer")."""

    capacity: int = 1_000_000
    """|B|_max, chunk transitions in the main buffer. The paper does not state it; 1M never evicts in a run here."""
    success_ratio: float = 0.2
    """rho_succ: fraction of each batch drawn from the success buffer (PARL table: 0.20)."""
    success_min_size: int = 20
    """The success buffer joins the mixture once it holds this many transitions (PARL table: 20)."""
    batch_size: int = 64
    """Transitions per actor or critic batch (PARL table: 64)."""

    @property
    def success_capacity(self) -> int:
        """max(10,000, 0.5 |B|_max), as the "Success Buffer" appendix sets it."""
        return max(10_000, self.capacity // 2)


@dataclass(frozen=True)
class FlowTrainConfig:
    """One flow-matching training run: pretraining the generalist, or Stage I behaviour cloning."""

    steps: int = 16_000
    """Gradient steps (Stage I table: training steps 16,000)."""
    batch_size: int = 32
    """Observations per batch (Stage I table: 32)."""
    peak_lr: float = 2.5e-5
    """Learning rate after warmup (Stage I table: 2.5e-5)."""
    min_lr: float = 2.5e-6
    """Floor of the cosine decay (Stage I table: 2.5e-6)."""
    warmup_steps: int = 50
    """Linear warmup from 0 to peak_lr (Stage I table: 50)."""
    decay_steps: int = 100_000
    """Length of the cosine from peak_lr to min_lr; training may stop before it ends (appendix "BC Implementation":
    decay over 100,000 steps, stopped at 16,000)."""
    betas: tuple[float, float] = (0.9, 0.95)
    """AdamW betas (Stage I table: 0.9, 0.95)."""
    weight_decay: float = 1e-10
    """AdamW weight decay (appendix "BC Implementation": 1e-10)."""
    grad_clip: float = 1.0
    """Global gradient-norm clip (Stage I table: 1.0)."""
    flow_samples: int = 1
    """(noise, t) draws per observation sharing one backbone pass; 1 is the plain flow-matching loss."""
    ema_decay: float = 0.0
    """Decay of an exponential moving average of the weights that becomes the output; 0 turns it off."""
    log_every: int = 100
    """Steps per line of metrics.jsonl."""
    checkpoint_every: int = 1_000
    """Steps between resumable checkpoints."""


def pretrain_flow_config() -> FlowTrainConfig:
    """Pretraining of the embedded generalist (not in the paper, which starts from pi0.5's released weights).

    Sized so that pretraining on the 45 ML45 training tasks takes about an hour on 2 CPU cores (measured: see
    ``results/generalist/``); EMA weights and 4 flow samples per observation are common practice for flow/diffusion
    policies and cost ~15 % per step here.
    """
    return FlowTrainConfig(steps=12_000, batch_size=256, peak_lr=3e-4, min_lr=3e-5, warmup_steps=500,
                           decay_steps=11_500, betas=(0.9, 0.95), weight_decay=1e-4, grad_clip=1.0, flow_samples=4,
                           ema_decay=0.999, log_every=100, checkpoint_every=1_000)


@dataclass(frozen=True)
class PretrainConfig:
    """``midas pretrain``: scripted demonstrations at full randomization, multi-task flow matching, per-task evaluation."""

    tasks: str = "ML45-train"
    """Split name or comma-separated task list to pretrain on (default: the 45 ML45 training tasks)."""
    demos_per_task: int = 50
    """Successful scripted demonstrations per task, full randomization."""
    paraphrases: bool = True
    """Train on each task's instruction and its two paraphrases, drawn per sample (language robustness)."""
    eval_episodes: int = 50
    """Evaluation episodes per task after training (the issue's protocol: 50, full randomization)."""
    expert_noise_std: float = 0.0
    """Std of a Gaussian offset added to the scripted expert's actions while its demonstrations are collected, drawn
    per action value every chunk length of primitive steps and held in between; the noisy actions are executed and
    stored, so the generalist learns many chunks per state (not in the paper, whose pi0.5 was trained on varied human
    data; 0: the deterministic experts, whose generalist's chunks hardly depend on the flow's noise,
    results/stage2/noise_sensitivity.md)."""
    train: FlowTrainConfig = field(default_factory=pretrain_flow_config)


@dataclass(frozen=True)
class StageIConfig:
    """Stage I: LoRA behaviour cloning of the generalist on K demonstrations (appendix "BC Implementation")."""

    lora_rank: int = 32
    """LoRA rank on the backbone's attention and feed-forward layers (Stage I table: 32)."""
    lora_alpha: int = 32
    """LoRA scaling alpha (Stage I table: 32)."""
    lora_dropout: float = 0.0
    """Not stated in the paper; 0 (OpenPI's LoRA default)."""
    state_recenter_sd: float = 0.0
    """Not in the paper: re-centre the generalist's state normalisation on the demonstrations for every state value
    whose mean over the demonstrations lies more than this many pretraining standard deviations from the pretraining
    mean (its std is kept; 0 keeps the pretraining normalisation). A value that hardly varied in pretraining has its
    std at the 1e-2 floor, so a new task can put it 100 std away, where it swamps its token: the frozen input
    projection and the LayerNorm after it then erase the rest of that token, such as an object's position
    (results/libero/normalization/README.md)."""
    state_recenter_std: float = 0.0
    """Not in the paper: with ``state_recenter_sd`` on, also raise the std of every re-centred value to at least
    this, in the state's own units (0 keeps the pretraining std). A re-centred value whose pretraining std sat at
    the 1e-2 floor turns a centimetre of episode-to-episode variation into a whole std; 0.1 (10 cm of position, a
    tenth of a rotation matrix entry's range) keeps that variation small beside the token's other values."""
    train: FlowTrainConfig = field(default_factory=FlowTrainConfig)


@dataclass(frozen=True)
class StageIIConfig:
    """Stage II: residual RL on the frozen pi_base^K (paper table "PARL hyperparameters" and appendix "MiDaS").

    The run's schedule (online budget, evaluations, checkpoints) is shared by every algorithm of the loop; the
    baselines' update settings are in their own sections (``dice_rl``, ``dsrl``).
    """

    algorithm: str = "midas"
    """Whose update runs on the shared loop: "midas", "dice-rl" or "dsrl"."""

    bottleneck_dim: int = 200
    """VLM embedding bottleneck dim (PARL table: 200)."""
    hidden: tuple[int, ...] = (512, 512, 512)
    """Hidden dimensions of actor and critics (PARL table: (512, 512, 512))."""
    proprio_state: bool = False
    """The learners (MiDAS's actor and critics, and the baselines' on the same loop) also see the robot's
    proprioceptive state (Meta-World: hand position and gripper opening), appended after the embedding's bottleneck.
    The text names only the mean-pooled embedding and the base chunk as inputs; the authors' release adds the robot
    state (``add_states=1``). A loop setting, so that every method of a table sees the same state."""
    critic_layer_norm: bool = True
    """LayerNorm after each hidden layer of the critics. The paper's text says "3-layer MLP ... ReLU" and is silent on
    normalisation; the authors' release uses LayerNorm before each ReLU (``use_layer_norm=True``), so the paper preset
    follows it. False is the plain MLP."""
    num_critics: int = 10
    """Number of Q-networks (PARL table: 10), reduced by their mean in targets."""
    target_reduction: str = "mean"
    """How the target ensemble's J values at (s', a') become one: "mean" (PARL table) or "min" (pessimistic; not in
    the paper, an option from the Stage II diagnosis in results/stage2/README.md)."""
    clip_targets: bool = False
    """Clip TD targets to the values a -1/0 chunk reward allows, [-1 / (1 - gamma^C), 0] (not in the paper)."""
    tau: float = 0.05
    """Target network update rate (PARL table: 0.05)."""
    actor_lr: float = 1e-4
    """Actor learning rate (PARL table: 1e-4)."""
    critic_lr: float = 3e-4
    """Critic learning rate (PARL table: 3e-4)."""
    grad_clip: float = 1.0
    """Global gradient-norm clip (PARL table: 1.0)."""
    candidates: int = 16
    """PA-RL candidate samples N (PARL table: 16)."""
    elites: int = 8
    """PA-RL elite samples M (PARL table: 8)."""
    parl_steps: int = 30
    """PA-RL gradient-ascent steps on Q (PARL table: 30)."""
    parl_step_size: float = 1e-3
    """PA-RL step size (PARL table: 1e-3): the gradient's multiplier with ``parl_ascent="gradient"``, the L2 length of
    each step with "normalized"."""
    parl_ascent: str = "gradient"
    """PA-RL's ascent step: "gradient", a <- a + eta * grad_a Q (eq. parl_refine and the release), or "normalized",
    a <- a + eta * g / ||g|| over the flattened chunk (not in the paper or the release). Here the critics' action
    gradient is small (L2 0.14 over a 40-value chunk at the base chunks of a box-close seed 2 run after 3,000 online
    chunks), so 10 steps of 1e-3 move a chunk by 0.0014 and raise its Q by 0.001: PA-RL selects, it does not refine
    (results/stage2-ascent/README.md)."""
    parl_base_candidate: bool = True
    """Add the clipped base chunk clip(a_base, -1, 1) to the N candidates (N + 1 ranked, refined if among the top M), so
    that the target can always fall back to the data's chunk. Not in the text (Algorithm 1: N candidates from pi_res);
    the authors' release does it (``b_o_n=1``), so the paper preset follows it. False: the N actor samples only."""
    parl_data_candidate: bool = False
    """Add each transition's executed chunk (the demonstration's on demos, the noisy online chunk on rollouts) to the
    ranked candidates, clipped to the box (and the trust region, if on). Not in the paper or the release: an
    in-sample candidate, whose Q the critics fit directly by TD, so best-of-N can prefer an explored chunk that paid
    off without trusting the critics' extrapolation to chunks never tried (the sample MSE shrinks the actor's std to
    its floor, so its N samples are one chunk and PA-RL otherwise chooses only between it and the base chunk).
    Measured on the cpu preset with chunk noise: bin-picking seed 1 12 %, hand-insert seed 1 24 %, against 30 and 48 %
    without it (results/stage2-chunk-noise/probes/README.md)."""
    parl_value_pessimism: float = 0.0
    """k in the value PA-RL ranks, refines and selects by: mean_j Q_j - k std_j Q_j over the J critics (0: the mean,
    the paper's and the release's). Not in the paper or the release: a lower confidence bound, so that best-of-N does
    not pick the chunks the ensemble disagrees on, which is how noisy candidates inflated the values
    (``parl_candidate_noise_std``; results/stage2-chunk-noise/probes/README.md). The TD target keeps
    ``target_reduction``."""
    policy_extraction: str = "parl"
    """How the actor learns from the critics online: "parl", PA-RL (Algorithm 1: rank, refine, distil), or "qgrad",
    a diagnostic that is not MiDAS: DICE-RL's TD3+BC-style loss on MiDAS's actor and critics, -mean_K Q(s, a_k) over
    K = ``candidates`` reparameterised actor chunks plus ``qgrad_penalty_weight`` x ||a_k - clip(a_base)||^2 on the
    states where DICE-RL's filter leaves that anchor on (``qgrad_filter_threshold``). Everything else (data, warmup,
    critics, schedule, acting) stays MiDAS's, so it isolates the policy update from the pipeline
    (results/stage2-inverse-hybrid/README.md)."""
    qgrad_penalty_weight: float = 1.0
    """With ``policy_extraction="qgrad"``: the anchor's weight (DICE-RL's lambda, its table's 1.0)."""
    qgrad_filter_threshold: float = 0.5
    """With ``policy_extraction="qgrad"``: the anchor is off where Q(s, a_mean) >= Q(s, a_base) and
    Q(s, a_mean) - MC(s) <= this (DICE-RL's epsilon, 0.5)."""
    distillation_target: str = "best"
    """What PA-RL distils: "best", the single refined elite with the highest mean Q after the ascent (eq. parl_refine
    distils "the optimized chunk a*", and the authors' release takes the argmax), or "elites", all M refined elites
    (the appendix: "regresses toward the refined elite actions")."""
    learn_std: bool = True
    """The actor's regressions (the warmup and the "mse" distillation) fit a reparameterised sample of the actor
    instead of its mean chunk, so the log-std head is trained too (the appendix: "learned mean and log-standard-
    deviation heads"; the release's sample MSE with ``learn_std=1``). False fits the mean and leaves the std at
    ``actor_init_std``."""
    online_action: str = "mean"
    """How the online episodes act: "mean", the actor's deterministic chunk tanh(mu) (the authors' release: exploration
    comes from the stochastic base policy, re-sampled every chunk), or "sample", a draw of the actor. The text is
    silent."""
    exploration_std: float = 0.0
    """Std of Gaussian noise added to each value of the executed chunk in online episodes, clipped to [-1, 1] (not in
    the paper or the release: 0). The release explores through pi0.5's stochastic chunks; the generalist here was
    pretrained on deterministic scripted experts, so pi_base^K's chunks hardly vary (results/stage2/
    noise_sensitivity.md) and without noise the online data holds one action per state."""
    exploration_noise: str = "step"
    """How ``exploration_std``'s noise varies over a chunk: "step", independent per primitive step and action value
    (zero-mean jitter that the arm's position control largely averages out over the C steps), or "chunk", one offset
    per action value drawn per chunk and held over its C steps, so the chunk as a whole moves, as a stochastic
    generalist's samples do and as ``midas pretrain --expert-noise-std`` perturbs the experts (not in the paper or the
    release, which add no noise). ``parl_candidate_noise_std``'s noise varies the same way."""
    parl_candidate_noise_std: float = 0.0
    """Std of Gaussian noise added to each PA-RL candidate drawn from the actor, clipped to [-1, 1] (not in the paper
    or the release: 0). The sample MSE shrinks the actor's std to its floor (0.0067) in the warmup, so its N samples
    are one chunk and best-of-N selects nothing; in the release the stochastic pi0.5 proposal keeps some spread in
    what the critics see. With the cpu preset's ``exploration_std`` the online chunks are the actor's mean plus noise
    of 0.1; drawing the candidates with the same noise ranks chunks from the distribution the critics were trained
    on."""
    precision: str = "fp32"
    """Precision of the critics' matmuls in TD updates and PA-RL: "fp32", "bf16" (bfloat16 autocast: on a CPU with
    AMX / AVX-512 BF16 the PA-RL ascent runs ~2x faster; weights, losses, TD targets and actions stay float32;
    agreement with fp32 is tested, speed in benchmarks/update_cost.py), or "auto": bf16 where the CPU has AVX-512 BF16
    or AMX, fp32 elsewhere (on an AVX2-only CPU bfloat16 is emulated, ~15x slower than fp32; the run's provenance
    records what it resolved to). Not a paper setting: fp32 in the paper preset, auto in the cpu preset."""
    compile: bool = False
    """``torch.compile`` the critics' action-dependent forward in PA-RL's ranking, ascent and scoring, and the critics'
    forward (with its backward) in the TD update and its target (inductor fuses the LayerNorms, ReLUs and bf16 casts
    that take most of the eager time; it needs a C++ compiler, and where compilation fails midas warns and runs
    eagerly). Compiling costs ~10-60 s once per run. Not a paper setting: off in the paper preset, on in the cpu
    preset."""
    base_proposal_noise_std: float = 0.0
    """Std of Gaussian noise added to pi_base^K's chunk in online episodes before the actor sees it, clipped to
    [-1, 1]; the noisy chunk is stored as the transition's base chunk, so PA-RL's base candidate carries the
    exploration (not in the paper or the release: 0). It makes the proposal stochastic as pi0.5's is, where
    ``exploration_std`` perturbs the executed chunk after the actor. Evaluation uses the noiseless base chunk."""
    critic_updates_per_step: float = 30
    """Critic updates per chunked env step (PARL table: 30); a fraction spreads them (0.25: one per 4 chunks)."""
    actor_updates_per_step: float = 10
    """Actor updates per chunked env step (PARL table: 10); fractions as above."""
    actor_start_env_steps: int = 0
    """Online chunks before the first PA-RL actor update (not in the paper: 0). Until then the critics learn from the
    residual actor's exploration around the base chunks while the actor stays as the warmup left it."""
    collect_noise_std: float = 0.0
    """Gaussian noise added to pi_base^K's chunks while collecting B_warm, clipped to the box (not in the paper: 0)."""
    demo_chunk_stride: int = 1
    """Primitive steps between the starts of the K demonstrations' chunk transitions in B and B_succ. 1: a chunk
    starting at every step, as the authors' release loads demonstrations (T - C windows of stride 1); with K = 1 this
    puts ~100 transitions in B_succ instead of ~10, above ``replay.success_min_size`` (20), so success balancing is on
    from the first warmup step. 0: consecutive chunks, as executed. The text is silent."""
    warmup_actor_target: str = "executed"
    """What the warmup actor regresses onto: "executed", each transition's executed chunk: pi_base^K's chunk on its
    rollouts and the demonstration's own chunk on the K demos (the authors' release: its BC warmup fits the stored
    action, so on demonstrations the actor learns the demo's correction of the base), or "base", clip(a_base, -1, 1)
    at every state (eq. residual_bc_warmup: "train the residual actor to reproduce this base proposal"). The two differ
    only on the demonstrations; with a pi_base^K that the K demos did not teach well (box-close seed 2: 0 %),
    "base" leaves the actor no way to the demo's actions (results/stage2-warmup-target/README.md)."""
    warmup_actor_source: str = "mixed"
    """Where the offline warmup's actor batches come from: "mixed", success-balanced batches of B_warm and B_succ
    (the text's B_warm, and the release), or "success", B_succ alone (the demonstrations, and any success), as
    DICE-RL's warmup does (not in the paper). With "mixed" and the "executed" target, B_warm's rollouts teach the actor
    pi_base^K's own chunk at every state the demonstrations do not cover; where pi_base^K fails (box-close seed 2:
    0 %), that is a failing policy (results/stage2-ascent/README.md)."""
    demo_warmup_passes: int = 10
    """Before B_warm is collected, ``demo_warmup_passes`` x (demo transitions) steps of ``warmup_updates`` critic TD
    and actor warmup updates on the K demonstrations alone (the release's demo BC warmup, ``demo_bc_warmup_utd`` 10).
    Not in the text: 0 skips it."""
    warmup_env_steps: int = 10_000
    """Chunked env steps of pi_base^K rollouts that fill B_warm (appendix: 10,000)."""
    warmup_steps: int = 10_000
    """W: offline warmup steps (PARL table: BC warmup steps 10,000)."""
    warmup_updates: int = 8
    """Critic and actor updates per warmup step (PARL table: 8 each)."""
    online_env_steps: int = 30_000
    """Chunked env steps of online interaction. Not in the table (the paper plots curves per task); 30,000 chunks
    is 300,000 primitive steps."""
    eval_every: int = 1_000
    """Chunked env steps between periodic evaluations (success against env steps)."""
    eval_episodes: int = 50
    """Episodes of the final evaluation (the protocol: 50)."""
    curve_eval_episodes: int = 50
    """Episodes of each periodic evaluation on the learning curve."""
    distillation: str = "mse"
    """PA-RL distillation loss: "mse" regresses the actor's mean chunk onto the refined elites (the appendix: "regresses
    toward the refined elite actions"); "nll" maximises their likelihood, which diverged here (hand-insert, cpu preset:
    actor loss 26 at the first online update, 0 of 9 online episodes successful from a 36 % BC policy)."""
    actor_init_std: float = 0.1
    """Initial pre-tanh std of the actor (not in the paper). With ``learn_std`` the warmup's sample MSE trains it from
    here; without, it stays this value throughout."""
    fresh_base_samples: bool = True
    """Draw a new base chunk from pi_base^K at every update (Algorithm 1, lines 6 and 19); False reuses the chunk drawn
    when the transition was collected (one draw per state, cheaper on a CPU)."""
    use_base_action: bool = True
    """The actor sees the base chunk (ablation: "no base action in the actor's input")."""
    residual_scale: float = 0.0
    """0: the actor predicts the executed chunk (the paper). > 0: ablation "additive bounded residual",
    a_exec = clip(a_base + residual_scale * tanh(u), -1, 1) (0.5 is DICE-RL's alpha)."""
    success_bc_weight: float = 0.0
    """Ablation "persistent success-only BC penalty": this weight times the squared error between the actor's mean
    chunk and the executed chunk, on the batch rows drawn from B_succ, is added to every PA-RL update (0: off)."""
    trust_region: float = 0.0
    """PA-RL trust-region radius around the base chunk, per action value. 0: off (the simulation PARL table has none);
    the real-world PARL table uses 0.2 (joints; grippers uncapped). When on, the policy's chunks (executed, TD-target
    and PA-RL candidates) and the refined elites are kept within [a_base - r, a_base + r]. Off in both presets; with
    0.2 on the cpu preset, seed 0, door-lock went from 58 % (off) to 100 %, with pi_base^1 at 66 %
    (results/bench-pilot/README.md)."""
    trust_region_gripper_free: bool = True
    """Leave the last action dimension (the gripper) uncapped by the trust region, as the real-world table does. Here
    the uncapped gripper is where the policy moves most (mean gap to the base chunk 0.31-0.76 at the end of a run,
    against 0.06-0.10 for x, y, z; results/trust-region-gripper/README.md); false caps it too."""
    checkpoint_every: int = 1_000
    """Chunked env steps between resumable checkpoints (taken at the end of the episode that crosses it)."""


@dataclass(frozen=True)
class DiceRLConfig:
    """The DICE-RL baseline (paper appendix "Baselines / DICE-RL" and its table), on the shared Stage II loop."""

    residual_scale: float = 0.5
    """alpha in a_exec = clip(a_base + alpha * delta, -1, 1) (table: residual scale 0.5)."""
    num_critics: int = 10
    """Critic ensemble size, reduced by its mean (table: 10, mean)."""
    hidden: tuple[int, ...] = (512, 512, 512)
    """Hidden widths of actor and critics (table: hidden dimensions 512; three layers as MiDAS's)."""
    bottleneck_dim: int = 200
    """Embedding bottleneck, as MiDAS's (not in the DICE-RL table), so that both see the same state."""
    tau: float = 0.05
    """Target update rate (table: 0.05)."""
    actor_lr: float = 1e-4
    """(table: 1e-4)"""
    critic_lr: float = 3e-4
    """(table: 3e-4)"""
    grad_clip: float = 1.0
    """(table: max grad norm 1.0)"""
    action_samples: int = 16
    """K residual samples per state in the critic's bootstrap target and the actor's objective (table: 16)."""
    penalty_weight: float = 1.0
    """lambda of the filtered zero-residual penalty lambda * alpha^2 * ||delta||^2 (table: 1.0)."""
    filter_threshold: float = 0.5
    """epsilon: the penalty is off where Q(s, a_cur) >= Q(s, a_base) and Q(s, a_cur) - MC <= epsilon (table: 0.5)."""
    offline_ratio_start: float = 0.5
    """Fraction of each batch from the offline (demonstration) buffer at the first online step (table: 0.5)."""
    offline_ratio_end: float = 0.1
    """... decayed linearly to this (table: 0.1) ..."""
    ratio_decay_steps: int = 500
    """... over this many online env steps, one gradient step each (table: ratio decay horizon 500)."""
    collect_env_steps: int = 500
    """Chunks of pi_base^K rollouts before learning starts (table: online update start 500 steps)."""
    warmup_steps: int = 500
    """Demo BC warmup steps (the table gives its UTD, 10, not its length; 500 here, the online start)."""
    warmup_updates: int = 10
    """Actor BC (onto the demonstration's chunks) and critic TD updates per warmup step (table: demo BC warmup UTD 10)."""
    critic_updates_per_step: float = 20
    """(table: critic updates per step 20)"""
    actor_updates_per_step: float = 10
    """(table: actor updates per step 10)"""
    actor_init_std: float = 0.1
    """Initial pre-tanh std of delta (not in the table; MiDAS's value)."""
    exploration_std: float = 0.0
    """Std of Gaussian noise added to the actor's sampled chunk in online episodes, clipped to [-1, 1], as
    ``stage2.exploration_std`` (not in DICE-RL's table: 0, it explores by sampling its residual). The bench method
    "dice-rl-held-noise" gives DICE-RL MiDAS's cpu exploration (0.1, held over the chunk), so that the two methods
    compare at equal exploration."""
    exploration_noise: str = "step"
    """How ``exploration_std``'s noise varies over a chunk: "step" or "chunk", as ``stage2.exploration_noise``."""
    precision: str = "fp32"
    """Precision of the critics' matmuls in DICE-RL's TD targets, critic loss, anchor filter and actor objective: "fp32",
    "bf16" or "auto" (bfloat16 autocast, as ``stage2.precision``; weights, losses and targets stay float32). Not a paper
    setting: fp32 in both presets until its success is checked against fp32."""
    compile: bool = False
    """``torch.compile`` the critics' action-dependent forward in the "parl" extraction's ranking and ascent (as
    ``stage2.compile``; "td3bc" does not use it). Not a paper setting."""
    policy_extraction: str = "td3bc"
    """How the actor uses the critics: "td3bc", DICE-RL's (ascend mean_K Q through the actor with the filtered anchor),
    or "parl", a diagnostic that is neither paper's method: MiDAS's PA-RL extraction (the ``parl_*`` values below, the
    zero residual as an extra candidate, the best refined chunk as the target of a mean-chunk regression) on
    DICE-RL's critics, data and bounded residual, so that the two methods differ in their policy improvement alone."""
    parl_candidates: int = 16
    """"parl" only: residual samples ranked per state, besides the base chunk (PARL table: N = 16)."""
    parl_elites: int = 8
    """"parl" only: top-M refined (PARL table: M = 8)."""
    parl_steps: int = 30
    """"parl" only: gradient-ascent steps on Q, inside the residual's reach (PARL table: 30)."""
    parl_step_size: float = 1e-3
    """"parl" only: ascent step size (PARL table: 1e-3)."""


@dataclass(frozen=True)
class DSRLConfig:
    """The DSRL baseline: SAC in the initial-noise space of the frozen pi_base^K (paper appendix "DSRL" and table)."""

    hidden: tuple[int, ...] = (128, 128, 128)
    """Actor and critic hidden widths (table: (128, 128, 128))."""
    bottleneck_dim: int = 200
    """Each network first maps the frozen embedding through MiDAS's bottleneck (linear, LayerNorm, tanh; 200-d), so
    that both methods learn on the same state; the DSRL table does not say. Without it (0: the raw embedding) the first
    hand-insert run diverged: Q reached +14,000 within 1,500 online chunks (the embedding's values reach 8 with a
    per-dimension std of 0.06 across states)."""
    actor_lr: float = 1e-4
    """(table: 1e-4)"""
    critic_lr: float = 3e-4
    """(table: 3e-4)"""
    temperature_lr: float = 3e-4
    """(table: 3e-4)"""
    updates_per_step: float = 20
    """Critic and actor updates per chunked env step (table: update-to-data ratio 20)."""
    noise_magnitude: float = 1.0
    """The actor's noise lies in [-m, m]^(C x A) (table: action noise magnitude 1.0)."""
    collect_env_steps: int = 500
    """Chunks of pi_base^K (noise ~ N(0, I)) before updates start (table: online update start 500 steps)."""
    num_critics: int = 2
    """Q-networks, reduced by their min in the target (SAC's clipped double Q; not in the table)."""
    tau: float = 0.005
    """Target update rate (SAC's default; not in the table)."""
    initial_temperature: float = 1.0
    """Starting entropy temperature (SAC's default; not in the table)."""
    target_entropy_per_value: float = 0.0
    """Target entropy per noise value (not in the table): 0, as in the DSRL authors' released configuration
    (``target_ent: 0.0``). SAC's usual -|A| (-1 per value) diverged here: Q reached +3,000 on hand-insert."""
    critic_layer_norm: bool = True
    """LayerNorm in the critics' hidden layers (not in the table; the DSRL authors' configuration uses layer norm)."""
    stochastic_eval: bool = True
    """Evaluate with noise drawn from the actor (its tanh-Gaussian fed the evaluation's own N(0, I) draws, so episodes
    stay reproducible), as the DSRL authors' configuration does (``deterministic_eval: False``); False uses the actor's
    mean noise, which at the start is ~0, pi_base^K's zero-noise mode, not pi_base^K itself."""
    grad_clip: float = 1.0
    """Global gradient-norm clip (not in the table; MiDAS's value)."""


@dataclass(frozen=True)
class FilteredBCConfig:
    """The Filtered BC baseline (paper appendix "Baselines / Filtered BC" and its table)."""

    rounds: int = 20
    """(table: number of rounds 20)"""
    rollouts_per_round: int = 20
    """Rollouts of the current policy per round (table: 20)."""
    steps_per_round: int = 500
    """Stage I gradient steps per round on demos + all successes so far (table: 500; total 10,000)."""
    batch_size: int = 16
    """(table: 16)"""
    peak_lr: float = 2.5e-5
    """(table: 2.5e-5). Each round restarts the pi0.5 schedule (50 warmup steps, cosine toward ``min_lr`` over 100,000
    steps; ``round_train_config``), so the rate stays near its peak within a round's 500 steps."""
    min_lr: float = 2.5e-6
    """(table: 2.5e-6)"""
    eval_every_rounds: int = 5
    """Rounds between learning-curve evaluations (not in the table)."""


@dataclass(frozen=True)
class Config:
    """Everything a midas run is configured by; saved as JSON in every run folder."""

    preset: str = "paper"
    """The preset the values came from (``--preset``): "paper" or "cpu"."""
    env: EnvConfig = field(default_factory=EnvConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    stage1: StageIConfig = field(default_factory=StageIConfig)
    stage2: StageIIConfig = field(default_factory=StageIIConfig)
    dice_rl: DiceRLConfig = field(default_factory=DiceRLConfig)
    dsrl: DSRLConfig = field(default_factory=DSRLConfig)
    filtered_bc: FilteredBCConfig = field(default_factory=FilteredBCConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Config:
        """Rebuild a config from :meth:`to_dict` output; unknown keys are an error, missing ones take defaults."""
        return _build(cls, data, "config")


def apply_overrides(config: Config, overrides: list[str]) -> Config:
    """``["stage2.online_env_steps=2000", "replay.batch_size=32"]`` -> a new config (values parsed as JSON).

    Each value must have its field's type (``typing.get_type_hints`` of the dataclass: an int for ``int``, a list for
    a ``tuple``) and lie in the field's range (``FIELD_RANGES``); a bare word is a string. Anything else is refused
    with a sentence naming the override, before a command writes anything.
    """
    data = config.to_dict()
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep:
            raise MidasError(f"Override {item!r} has no '=': expected section.field=value.")
        *path, last = key.split(".")
        node, section = data, config
        for part in path:
            if not dataclasses.is_dataclass(getattr(section, part, None)):
                raise MidasError(f"Override {item!r}: {part!r} is not a config section.")
            node, section = node[part], getattr(section, part)
        names = [f.name for f in dataclasses.fields(section)]
        if last not in names or dataclasses.is_dataclass(getattr(section, last)):
            raise MidasError(f"Override {item!r}: no field {last!r} there; expected one of {sorted(names)}.")
        node[last] = _override_value(item, key, raw, typing.get_type_hints(type(section))[last], getattr(section, last))
    return Config.from_dict(data)


def _override_value(item: str, key: str, raw: str, kind: Any, current: Any) -> Any:
    """The value of one override, as its field's type ``kind`` and range take it."""
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw  # a bare string
    if kind is str and not isinstance(value, str):
        value = raw  # a string field takes the text as written ("stage2.precision=bf16", "pretrain.tasks=1")
    given = repr(value) if isinstance(value, str) else json.dumps(value)
    try:
        value = typed_value(value, kind)
    except ValueError:
        example = current if isinstance(current, str) else json.dumps(current)
        raise MidasError(f"Override {item!r}: {key} is {given}: expected {_describe(kind)} ({_annotation(kind)}),"
                         f" e.g. {example}.") from None
    valid, expected = FIELD_RANGES.get(key.rsplit(".", 1)[-1], (None, None))
    if valid is not None and not valid(value):
        raise MidasError(f"Override {item!r}: {key} is {given}: expected {expected}.")
    return value


def typed_value(value: Any, kind: Any) -> Any:
    """``value`` (as JSON reads it) as a field of type ``kind`` holds it; ValueError if it is not of that type.

    Ints are not booleans, floats take ints and must be finite, a tuple reads from a JSON list (of the right length
    when the tuple has one). A type this does not know is taken as given.
    """
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if kind is bool:
        ok = isinstance(value, bool)
    elif kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif kind is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        value = float(value) if ok else value
    elif kind is str:
        ok = isinstance(value, str)
    elif kind is type(None):
        ok = value is None
    elif origin in (tuple, list):
        ok = isinstance(value, (list, tuple))
        if ok and origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ValueError(kind)
            value = tuple(typed_value(v, k) for v, k in zip(value, args))
        elif ok:
            value = [typed_value(v, args[0]) for v in value] if args else list(value)
            value = tuple(value) if origin is tuple else value
    elif origin in (typing.Union, types.UnionType):
        for option in args:
            with contextlib.suppress(ValueError):
                return typed_value(value, option)
        ok = False
    elif origin is typing.Literal:
        ok = value in args
    else:
        ok = True
    if not ok:
        raise ValueError(kind)
    return value


_WORDS = {bool: ("true or false", "booleans"), int: ("an integer", "integers"), float: ("a number", "numbers"),
          str: ("a string", "strings"), type(None): ("null", "nulls")}


def _describe(kind: Any, plural: bool = False) -> str:
    """What a value of type ``kind`` is, in words: "an integer", "a list of integers"."""
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if kind in _WORDS:
        return _WORDS[kind][plural]
    if origin in (tuple, list):
        if origin is tuple and args and args[-1] is not Ellipsis:
            return f"a list of {len(args)} {_describe(args[0], plural=True) if len(set(args)) == 1 else 'values'}"
        return f"a list of {_describe(args[0], plural=True) if args else 'values'}"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(option, plural) for option in args)
    if origin is typing.Literal:
        return f"one of {list(args)}"
    return _annotation(kind)


def _annotation(kind: Any) -> str:
    return kind.__name__ if isinstance(kind, type) and not typing.get_args(kind) else str(kind).replace("typing.", "")


def _at_least(low: float) -> Callable[[Any], bool]:
    return lambda value: value >= low


# What each field's docstring says its values must be, where a value outside would fail later (a traceback from torch,
# or an error after the run folder was written) or run silently wrong, and no agent constructor checks it already.
# Keyed by field name: a name means the same in every section (batch_size of the replay, of Stage I, of Filtered BC).
FIELD_RANGES: dict[str, tuple[Callable[[Any], bool], str]] = {
    **dict.fromkeys(("chunk_size", "max_episode_steps", "capacity", "batch_size", "num_critics", "candidates", "elites",
                     "parl_candidates", "parl_elites", "lora_rank", "steps", "eval_episodes", "curve_eval_episodes", "eval_every", "checkpoint_every"),
                    (_at_least(1), "an integer >= 1")),
    "hidden": (lambda widths: len(widths) > 0 and min(widths) >= 1, "a non-empty list of layer widths >= 1"),
    **dict.fromkeys(("actor_lr", "critic_lr", "temperature_lr", "peak_lr", "min_lr"),
                    (_at_least(0), "a learning rate >= 0")),
    **dict.fromkeys(("tau", "success_ratio", "offline_ratio_start", "offline_ratio_end"),
                    (lambda value: 0 <= value <= 1, "a fraction in [0, 1]")),
    "gamma": (lambda value: 0 < value <= 1, "a discount in (0, 1]"),
    "lora_dropout": (lambda value: 0 <= value < 1, "a dropout probability in [0, 1)"),
    **dict.fromkeys(("grad_clip", "actor_init_std", "lora_alpha"), (lambda value: value > 0, "a value > 0")),
    **dict.fromkeys(("weight_decay", "parl_step_size", "penalty_weight", "success_bc_weight", "expert_noise_std"),
                    (_at_least(0), "a value >= 0")),
    "state_recenter_sd": (_at_least(0), "a number of standard deviations >= 0 (0 turns it off)"),
    "state_recenter_std": (_at_least(0), "a std >= 0 in the state's units (0 keeps the pretraining std)"),
    **dict.fromkeys(("warmup_env_steps", "warmup_steps", "warmup_updates", "online_env_steps", "parl_steps",
                     "collect_env_steps", "critic_updates_per_step", "actor_updates_per_step", "updates_per_step",
                     "actor_start_env_steps", "success_min_size", "ratio_decay_steps", "decay_steps"),
                    (_at_least(0), "a count >= 0")),
}


def _build(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise MidasError(f"Config section {where!r} is {type(data).__name__}: expected a JSON object.")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - known
    if unknown:
        raise MidasError(f"Unknown field(s) {sorted(unknown)} in config section {where!r}: expected {sorted(known)}.")
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        kind = hints[key]
        if dataclasses.is_dataclass(kind):
            kwargs[key] = _build(kind, value, f"{where}.{key}")
            continue
        try:
            kwargs[key] = typed_value(value, kind)
        except ValueError:
            raise MidasError(f"Field {key!r} of config section {where!r} is {value!r}: expected {_describe(kind)}"
                             f" ({_annotation(kind)}).") from None
    return cls(**kwargs)


@dataclasses.dataclass(frozen=True)
class FieldDoc:
    """One value of a config as ``midas config`` lists it."""

    key: str  # "stage2.actor_lr", what --set names
    kind: Any  # its type annotation
    value: Any
    doc: str  # the field's docstring in this file, on one line
    expected: str | None  # its range from FIELD_RANGES, if it has one


def field_docs(config: Any, prefix: str = "") -> list[FieldDoc]:
    """Every value of ``config`` (a config dataclass) and of its sections, depth first, with its docstring.

    The docstrings are the string literals under the fields in this file, read by docstring_parser (the attribute
    docstrings that tyro shows in ``--help``); ``Config.preset`` is left out, since ``--preset`` picks the values.
    """
    import docstring_parser

    docs = {p.arg_name: " ".join((p.description or "").split())
            for p in docstring_parser.parse_from_object(type(config)).params if p.args[0] == "attribute"}
    hints = typing.get_type_hints(type(config))
    found = []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            found += field_docs(value, f"{prefix}{f.name}.")
        elif (prefix, f.name) != ("", "preset"):
            expected = FIELD_RANGES.get(f.name, (None, None))[1]
            found.append(FieldDoc(prefix + f.name, hints[f.name], value, docs.get(f.name, ""), expected))
    return found


def describe_type(kind: Any) -> str:
    """A type annotation as ``midas config`` shows it: ``int``, ``tuple[int, ...]``."""
    return _annotation(kind)


def paper_preset() -> Config:
    """Every value as the paper's tables give it."""
    return Config(preset="paper")


def cpu_preset() -> Config:
    """The paper preset sized for 2 CPU cores; every override says what measurement justified it.

    The chunked MDP and the buffers need no change on a CPU. Stage I: ``CPU_STAGE1_TRAIN``; Stage II:
    ``CPU_STAGE2_OVERRIDES``.
    """
    paper = paper_preset()
    return dataclasses.replace(paper, preset="cpu", stage1=dataclasses.replace(paper.stage1, train=CPU_STAGE1_TRAIN),
                               stage2=dataclasses.replace(paper.stage2, **CPU_STAGE2_OVERRIDES),
                               dice_rl=dataclasses.replace(paper.dice_rl, **CPU_DICE_RL_OVERRIDES))


# Stage I on 2 cores: 16,000 steps at batch 32 take ~12 min per run here (725 s on one thread beside other jobs), and
# the Stage I table needs 50 training runs. 2,000 steps with a 4x higher peak learning rate and the cosine completed within the run; the
# comparison against the paper preset on the same demonstrations is in results/stage1/README.md.
CPU_STAGE1_TRAIN = FlowTrainConfig(steps=2_000, batch_size=32, peak_lr=1e-4, min_lr=1e-5, warmup_steps=50,
                                   decay_steps=2_000)

# Stage II on 2 cores. At the paper's sizes one PA-RL actor update (64 states x 8 elites x 30 ascent steps through 10
# critics) takes ~1.9 s here and 10 run per chunk, so a chunk costs ~20 s of updates (results/stage2/update_cost.md).
# These sizes keep the method's structure (same networks, ensemble, PA-RL, success balancing, warmup) and cut counts;
# measured (wall_s in metrics.jsonl) before 11afb49 (0.25 PA-RL updates per chunk, fp32): 22 min per task alone with
# 2 threads (door-lock), 43-50 min single-threaded beside a second run, of which collecting B_warm takes 10-15 s, the
# warmup 1.5-3 min and the 3,000 online chunks the rest. With bf16 + compile at 0.25 PA-RL updates per chunk the
# online phase ran at 0.45 s per chunk single-threaded beside two other jobs (hand-insert seed 0), against 0.81 s at
# one update per chunk (box-close seed 2).
CPU_STAGE2_OVERRIDES: dict[str, Any] = dict(
    # paper 10,000 chunks of pi_base^K rollouts: cheap here (120 s), but on bin-picking seed 1 (pi_base^1 16 %) the
    # paper's 10,000 with the trust region ended at 0 % (1,000: 10 %; results/trust-region-seeds/README.md); 500, the
    # RL baselines' collection (their tables' "online update start 500"), so every RL method of a table spends the
    # same 500 + 3,000 chunked env steps
    warmup_env_steps=500,
    warmup_steps=1_000,  # paper 10,000
    warmup_updates=2,  # paper 8 critic and 8 actor updates per warmup step
    online_env_steps=3_000,  # about 60-100 episodes
    critic_updates_per_step=4,  # paper 30
    # paper 10: one PA-RL update every 4 chunks. With the fast path below an update costs 186 ms here against 781 ms in
    # eager fp32 (results/stage2/update_cost_fast.md), so one per chunk would cost what one per 4 did in fp32; it was
    # tried (commit 11afb49) on two cells of the noisy generalist: box-close seed 2 learnt earlier but swung and ended
    # at 54 % (74 % at 0.25), and hand-insert seed 0 collapsed from 45 % to 0 % (results/generalist-noise/README.md)
    actor_updates_per_step=0.25,
    # paper 30 gradient-ascent steps: 30 would nearly triple a PA-RL update (521 against 186 ms on the fast path), and
    # where a task is unsolved the critics are flat in the action, so the paper's step moves a chunk by ~1e-4 per step
    # (results/stage2-ascent/README.md): the 20 more steps would buy little
    parl_steps=10,
    # not paper settings, only speed: bfloat16 matmuls (AMX here) and the compiled critic forwards; success with them
    # was within the noise of fp32 on four cells (results/stage2/update_cost_fast.md; measured before the output layer
    # moved to fp32 and the TD update was compiled too); "auto" keeps fp32 on CPUs without AVX-512 BF16 / AMX, where
    # bf16 is emulated (a critic update 1.59 s against 0.10 s in fp32 on a 2-core AVX2 EPYC, one thread)
    precision="auto",
    compile=True,
    eval_every=500,
    curve_eval_episodes=20,  # the final evaluation keeps 50 episodes
    fresh_base_samples=False,  # reuse the base chunk drawn at collection (saves two base samples per update)
    # not in the paper: pi_base^K here is nearly deterministic (pretrained on scripted experts), so the release's
    # exploration through the base policy's samples does not happen; see exploration_std
    exploration_std=0.1,
    # not in the paper: the noise held over each chunk moves the arm where per-step jitter averages out; against the
    # per-step noise of results/table1-defaults it lifted box-close seed 2 from 6 to 80 % and hand-insert seed 0 from
    # 46 to 66 %, +13.8 points over 8 cells (results/stage2-chunk-noise/README.md)
    exploration_noise="chunk",
    checkpoint_every=500,
)


# DICE-RL on 2 cores: its critic target scores 16 samples through 10 critics and its actor loss 16 more, so one critic
# update costs ~3x a MiDAS one (101 ms against 33 ms on a quiet machine, actor update 153 ms;
# results/stage2/update_cost.md) and the table's 20 + 10 updates cost 3.6 s per chunk (a first run, at 4 + 2 and 16
# samples beside another job, took ~2 s per chunk). 8 samples and the table's 2:1 ratio at 2 + 1 updates cost 0.21 s,
# near MiDAS's cpu preset (0.31 s).
CPU_DICE_RL_OVERRIDES: dict[str, Any] = dict(
    action_samples=8,  # paper 16
    warmup_updates=2,  # paper 10
    critic_updates_per_step=2,  # paper 20
    actor_updates_per_step=1,  # paper 10
    parl_steps=10,  # paper 30, as MiDAS's cpu preset (only for policy_extraction="parl")
    # precision stays fp32, as in the table's DICE-RL runs: dice_rl.precision=bf16 takes 0.19 s of updates per chunk
    # against 0.27 s (benchmarks/update_cost.py --baselines-only), but it ended below fp32 on all three cells checked
    # (40 against 74-84 %, 40 against 50-54, 52 against 80; results/table1-10k/dice-precision/README.md)
)
# DSRL and Filtered BC run at the paper's sizes on 2 cores: DSRL's 128-wide networks make 20 updates per chunk cheap,
# and Filtered BC's 10,000 Stage I steps at batch 16 take minutes here.


PRESETS = {"paper": paper_preset, "cpu": cpu_preset}


def get_preset(name: str) -> Config:
    """Return the preset called ``name``."""
    if name not in PRESETS:
        raise MidasError(f"Unknown preset {name!r}: expected one of {sorted(PRESETS)}.")
    return PRESETS[name]()
