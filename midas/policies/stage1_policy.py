"""pi_base^K as a policy folder: a generalist checkpoint with LoRA adapters (peft) on its backbone and its own action
head, written by Stage I (``midas bc``, ``midas.algos.stage1``) and by each round of Filtered BC.

The folder holds only what changed, on top of its base checkpoint::

    config.json           type midas-stage1, the base checkpoint (path and SHA-256), LoRA and training settings,
                          the provenance (commit, command, times, load) of the command that wrote it
    adapter.safetensors   LoRA weights, the action head and the state normalisation

``load_stage1`` is the registry's loader of the type (``midas.policies.loading``).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import torch
from peft import LoraConfig, get_peft_model_state_dict, inject_adapter_in_model, set_peft_model_state_dict
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from midas.config import FIELD_RANGES, Config, StageIConfig
from midas.errors import MidasError, reason
from midas.io import atomic_directory, atomic_write_json
from midas.policies.folders import check_weights, policy_meta, shipped_folder, weights_record
from midas.policies.generalist.model import MAX_SIZE, GeneralistPolicy

FORMAT_VERSION = 1
ADAPTER_FILE = "adapter.safetensors"
NORMALIZATION = ("state_mean", "state_std")  # buffers of the generalist saved with the adapters


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def add_lora(policy: GeneralistPolicy, config: StageIConfig) -> GeneralistPolicy:
    """Freeze ``policy``, inject LoRA into its backbone, and unfreeze the action head (in place)."""
    lora = LoraConfig(r=config.lora_rank, lora_alpha=config.lora_alpha, lora_dropout=config.lora_dropout,
                      target_modules=policy.lora_target_modules(), bias="none")
    for p in policy.parameters():
        p.requires_grad_(False)
    inject_adapter_in_model(lora, policy)
    for name in policy.head_modules():
        for p in head_parameters(policy, name):
            p.requires_grad_(True)
    return policy


def head_parameters(policy: torch.nn.Module, name: str) -> list[torch.nn.Parameter]:
    """The parameters of the head module (or lone parameter) ``name`` of ``policy``."""
    target = getattr(policy, name)
    return [target] if isinstance(target, torch.nn.Parameter) else list(target.parameters())


def trainable_state(policy: GeneralistPolicy) -> dict[str, torch.Tensor]:
    """The LoRA weights (peft's names), the head's full weights and the state normalisation (which Stage I's
    ``state_recenter_sd`` may move off the base's)."""
    tensors = {f"lora.{k}": v for k, v in get_peft_model_state_dict(policy).items()}
    tensors.update({f"norm.{name}": getattr(policy, name) for name in NORMALIZATION})
    for name in policy.head_modules():
        target = getattr(policy, name)
        items = {"": target} if isinstance(target, torch.nn.Parameter) else dict(target.state_dict())
        tensors.update({f"head.{name}{'.' + k if k else ''}": v for k, v in items.items()})
    return {k: v.detach().contiguous() for k, v in tensors.items()}


def save_stage1_policy(policy: GeneralistPolicy, meta: dict[str, Any], folder: Path) -> None:
    """Write a Stage I policy folder (adapters + head, and ``meta`` as config.json) atomically."""
    with atomic_directory(folder, overwrite=True) as tmp:
        save_file(trainable_state(policy), str(tmp / ADAPTER_FILE))
        atomic_write_json(tmp / "config.json", meta | weights_record(tmp, ADAPTER_FILE))


def stage1_base(folder: Path, meta: dict[str, Any]) -> Path:
    """The base checkpoint a Stage I policy's config.json names: a shipped generalist ("default" for Meta-World's,
    "default:<family>" for another's), or the path midas bc was given, relative to the working directory it ran in,
    else to the policy folder."""
    shipped = shipped_folder(meta["base"])
    if shipped is not None:
        return shipped
    base = Path(meta["base"])
    return folder / base if not base.is_absolute() and not base.exists() else base


def load_stage1(folder: str | Path, base_override: str | Path | None = None) -> GeneralistPolicy:
    """pi_base^K: the base checkpoint with the saved adapters and head; refuses a base whose weights differ."""
    folder = Path(folder)
    meta = policy_meta(folder)  # a config.json that is not UTF-8 JSON of an object is refused there
    if meta.get("format_version") != FORMAT_VERSION:
        raise MidasError(f"{str(folder)!r} is a Stage I policy of format {meta.get('format_version')!r}: expected {FORMAT_VERSION}.")
    wrong = [key for key, kind in (("base", str), ("base_sha256", str), ("stage1", dict))
             if not isinstance(meta.get(key), kind)]
    if wrong:
        raise MidasError(f"{str(folder / 'config.json')!r} lacks a valid {wrong[0]!r}: expected the config.json"
                         " midas bc writes (base, base_sha256 and the stage1 settings).")
    config = Config.from_dict({"stage1": meta["stage1"]}).stage1  # the types checked, as for a run's config
    for name in ("lora_rank", "lora_alpha", "lora_dropout"):
        valid, expected = FIELD_RANGES[name]
        value = getattr(config, name)
        if not valid(value) or (name == "lora_rank" and value > MAX_SIZE):
            raise MidasError(f"{str(folder / 'config.json')!r} has stage1.{name} {value!r}: expected {expected}"
                             f"{f' up to {MAX_SIZE}' if name == 'lora_rank' else ''}.")
    base = Path(base_override) if base_override is not None else stage1_base(folder, meta)
    policy = GeneralistPolicy.load(base)
    if file_sha256(base / "model.safetensors") != meta["base_sha256"]:
        raise MidasError(f"The base checkpoint {str(base)!r} is not the one {str(folder)!r} was trained on:"
                         " expected weights with SHA-256 " + meta["base_sha256"][:12] + "…")
    add_lora(policy, config)
    try:
        tensors = load_file(str(folder / ADAPTER_FILE))
    except (OSError, SafetensorError, RuntimeError) as error:
        raise MidasError(f"Cannot read {str(folder / ADAPTER_FILE)!r} ({reason(error)}): expected safetensors adapters.") from None
    lora = {k[len("lora."):]: v for k, v in tensors.items() if k.startswith("lora.")}
    try:
        result = set_peft_model_state_dict(policy, lora)
    except RuntimeError as error:  # tensors of another LoRA rank than the config's
        raise MidasError(f"Adapters in {str(folder)!r} do not fit the base model and LoRA settings of its config.json"
                         f" ({reason(error, 120)}).") from None
    if getattr(result, "unexpected_keys", None):
        raise MidasError(f"Adapters in {str(folder)!r} do not fit the base model ({result.unexpected_keys[:3]}).")
    for name in NORMALIZATION:  # absent from folders written before it was saved: the base's then
        saved = tensors.get(f"norm.{name}")
        if saved is not None:
            if saved.shape != getattr(policy, name).shape:
                raise MidasError(f"The state normalisation in {str(folder / ADAPTER_FILE)!r} has shape"
                                 f" {tuple(saved.shape)}: expected {tuple(getattr(policy, name).shape)}, the base's.")
            getattr(policy, name).copy_(saved)
    expected = {k for k in trainable_state(policy) if k.startswith("head.")}
    head = {k: v for k, v in tensors.items() if k.startswith("head.")}
    if set(head) != expected:
        raise MidasError(f"The head weights in {str(folder)!r} do not match the base model: expected {len(expected)} tensors.")
    with torch.no_grad():
        for name in policy.head_modules():
            target = getattr(policy, name)
            if isinstance(target, torch.nn.Parameter):
                target.copy_(head[f"head.{name}"])
            else:
                target.load_state_dict({k[len(f"head.{name}."):]: v for k, v in head.items() if k.startswith(f"head.{name}.")})
    check_weights(folder, meta)
    for p in policy.parameters():
        p.requires_grad_(False)
    policy.eval()
    return policy
