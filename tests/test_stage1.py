import json

import pytest
import torch

from midas.algos.stage1 import train_stage1
from midas.policies.stage1_policy import add_lora, load_stage1
from midas.config import FlowTrainConfig, StageIConfig
from midas.errors import MidasError
from midas.policies import GeneralistPolicy
from midas.policies.loading import load_policy

TINY = StageIConfig(lora_rank=4, lora_alpha=4, train=FlowTrainConfig(steps=30, batch_size=8, peak_lr=1e-3, min_lr=1e-4,
                                                                     warmup_steps=5, decay_steps=30, checkpoint_every=10))


def obs_of(episode, n=6):
    return {"state": torch.from_numpy(episode.states[:n]), "instruction": [episode.instruction] * n}


def test_lora_targets_the_backbone_and_leaves_base_weights_frozen(tiny_base):
    policy = add_lora(GeneralistPolicy.load(tiny_base), TINY)
    trainable = {n for n, p in policy.named_parameters() if p.requires_grad}
    assert trainable and all("lora_" in n or n.split(".")[0] in policy.head_modules() for n in trainable)
    assert any(n.startswith("backbone.0.attn.q_proj.lora_A") for n in trainable)
    assert any(n.startswith("backbone.1.ffn_out.lora_B") for n in trainable)
    assert any(n.startswith("velocity_out") for n in trainable)
    assert not any(n.startswith(("language_proj", "state_proj", "token_type")) for n in trainable)


def test_stage1_trains_only_adapters_and_head(tiny_base, door_unlock_demo, tmp_path):
    base = GeneralistPolicy.load(tiny_base)
    base_weights = {k: v.clone() for k, v in base.state_dict().items()}
    policy = train_stage1(tiny_base, [door_unlock_demo], TINY, tmp_path / "bc", seed=0, quiet=True)
    after = {k.replace(".base_layer", ""): v for k, v in policy.state_dict().items() if "lora_" not in k}
    head = tuple(policy.head_modules())
    for name, before in base_weights.items():
        if name.startswith(head):
            continue
        torch.testing.assert_close(after[name], before, rtol=0, atol=0, msg=f"{name} changed")
    assert any(not torch.equal(after[n], base_weights[n]) for n in base_weights if n.startswith("velocity_out"))
    lora_b = [v for k, v in policy.state_dict().items() if "lora_B" in k]
    assert lora_b and any(v.abs().sum() > 0 for v in lora_b)  # B starts at zero; training moved it
    # the base checkpoint on disk is untouched
    torch.testing.assert_close(GeneralistPolicy.load(tiny_base).state_dict()["backbone.0.ffn_in.weight"],
                               base_weights["backbone.0.ffn_in.weight"], rtol=0, atol=0)


def test_stage1_save_load_gives_identical_actions(tiny_base, door_unlock_demo, tmp_path):
    policy = train_stage1(tiny_base, [door_unlock_demo], TINY, tmp_path / "bc", seed=0, quiet=True)
    obs, noise = obs_of(door_unlock_demo), torch.randn(6, 10, 4)
    expected = policy.sample(obs, noise)
    loaded = load_policy(tmp_path / "bc")  # a run folder resolves to its policy/
    torch.testing.assert_close(loaded.sample(obs, noise), expected, rtol=0, atol=0)
    meta = json.loads((tmp_path / "bc/policy/config.json").read_text())
    assert meta["type"] == "midas-stage1" and meta["demonstrations"] == 1 and meta["steps"] == 30


def test_stage1_resume_reaches_the_same_weights(tiny_base, door_unlock_demo, tmp_path):
    import dataclasses

    full = train_stage1(tiny_base, [door_unlock_demo], TINY, tmp_path / "full", seed=3, quiet=True)
    short = dataclasses.replace(TINY, train=dataclasses.replace(TINY.train, steps=10))
    train_stage1(tiny_base, [door_unlock_demo], short, tmp_path / "split", seed=3, quiet=True)  # "interrupted" at 10
    resumed = train_stage1(tiny_base, [door_unlock_demo], TINY, tmp_path / "split", seed=3, quiet=True)
    for (name, a), b in zip(full.state_dict().items(), resumed.state_dict().values()):
        torch.testing.assert_close(b, a, rtol=0, atol=0, msg=name)
    steps = [json.loads(line)["step"] for line in (tmp_path / "split/train/metrics.jsonl").read_text().splitlines()]
    assert steps == sorted(set(steps))  # no duplicated log lines after the resume


def test_stage1_refuses_another_base(tiny_base, door_unlock_demo, tmp_path):
    train_stage1(tiny_base, [door_unlock_demo], TINY, tmp_path / "bc", seed=0, quiet=True)
    other = GeneralistPolicy.load(tiny_base)
    with torch.no_grad():
        other.velocity_out.bias.add_(1.0)
    other.save(tmp_path / "other")
    with pytest.raises(MidasError, match="not the one"):
        load_stage1(tmp_path / "bc/policy", base_override=tmp_path / "other")


def test_recentering_moves_only_the_values_far_from_the_pretraining_mean(tiny_base):
    policy = GeneralistPolicy.load(tiny_base)
    mean, std = policy.state_mean.clone(), policy.state_std.clone()
    states = mean + std * torch.randn(50, len(mean)) * 0.1  # every value near its pretraining mean ...
    states[:, 3] = mean[3] + 7 * std[3]  # ... but these two, 7 and -4 std off
    states[:, 5] = mean[5] - 4 * std[5]
    moved = policy.recenter_state_normalization(states, max_sd=3.0)
    assert moved == [3, 5]
    torch.testing.assert_close(policy.state_mean[[3, 5]], states[:, [3, 5]].mean(dim=0))
    keep = [i for i in range(len(mean)) if i not in (3, 5)]
    torch.testing.assert_close(policy.state_mean[keep], mean[keep], rtol=0, atol=0)
    torch.testing.assert_close(policy.state_std, std, rtol=0, atol=0)


def test_recentering_raises_only_the_moved_values_std_to_the_floor(tiny_base):
    policy = GeneralistPolicy.load(tiny_base)
    policy.state_std[[2, 3, 4]] = torch.tensor([0.01, 0.01, 0.5])  # 2 stays put; 3 (tiny std) and 4 (wide) move
    mean, std = policy.state_mean.clone(), policy.state_std.clone()
    states = mean + std * torch.randn(50, len(mean)) * 0.1
    states[:, 3] = mean[3] + 9 * std[3]
    states[:, 4] = mean[4] - 9 * std[4]
    moved = policy.recenter_state_normalization(states, max_sd=3.0, min_std=0.1)
    assert moved == [3, 4]
    assert policy.state_std[3].item() == pytest.approx(0.1)  # raised to the floor
    assert policy.state_std[4].item() == pytest.approx(0.5)  # already above it: kept
    keep = [i for i in range(len(mean)) if i not in (3, 4)]
    torch.testing.assert_close(policy.state_std[keep], std[keep], rtol=0, atol=0)  # value 2 keeps its 0.01


def test_stage1_recentred_normalisation_is_saved_and_loaded(tiny_base, door_unlock_demo, tmp_path):
    import dataclasses

    base = GeneralistPolicy.load(tiny_base)
    far = ((torch.from_numpy(door_unlock_demo.states).mean(dim=0) - base.state_mean) / base.state_std).abs()
    threshold = 0.5  # some of the demonstration's values lie further out than this (the tiny base: mean 0, std 1)
    config = dataclasses.replace(TINY, state_recenter_sd=threshold)
    policy = train_stage1(tiny_base, [door_unlock_demo], config, tmp_path / "bc", seed=0, quiet=True)
    meta = json.loads((tmp_path / "bc/policy/config.json").read_text())
    assert meta["recentered_state_values"] == (far > threshold).nonzero().flatten().tolist()
    assert meta["recentered_state_values"] and not torch.equal(policy.state_mean, base.state_mean)
    loaded = load_stage1(tmp_path / "bc/policy")
    torch.testing.assert_close(loaded.state_mean, policy.state_mean, rtol=0, atol=0)
    obs, noise = obs_of(door_unlock_demo), torch.randn(6, 10, 4)
    torch.testing.assert_close(loaded.sample(obs, noise), policy.sample(obs, noise), rtol=0, atol=0)
    # off (the presets' default), the saved normalisation is the base's
    plain = train_stage1(tiny_base, [door_unlock_demo], TINY, tmp_path / "plain", seed=0, quiet=True)
    assert json.loads((tmp_path / "plain/policy/config.json").read_text())["recentered_state_values"] == []
    torch.testing.assert_close(load_stage1(tmp_path / "plain/policy").state_mean, base.state_mean, rtol=0, atol=0)
    assert torch.equal(plain.state_mean, base.state_mean)


def test_stage1_policy_without_a_saved_normalisation_keeps_the_base_one(tiny_base, door_unlock_demo, tmp_path):
    from safetensors.torch import load_file, save_file

    from midas.policies.folders import WEIGHTS_SHA256
    from midas.policies.stage1_policy import ADAPTER_FILE

    train_stage1(tiny_base, [door_unlock_demo], TINY, tmp_path / "bc", seed=0, quiet=True)
    adapter = tmp_path / "bc/policy" / ADAPTER_FILE
    tensors = load_file(str(adapter))
    save_file({k: v for k, v in tensors.items() if not k.startswith("norm.")}, str(adapter))  # as written before
    meta_file = tmp_path / "bc/policy/config.json"
    meta = json.loads(meta_file.read_text())
    del meta[WEIGHTS_SHA256]  # the recorded hash no longer matches the edited file
    meta_file.write_text(json.dumps(meta))
    base = GeneralistPolicy.load(tiny_base)
    torch.testing.assert_close(load_stage1(tmp_path / "bc/policy").state_mean, base.state_mean, rtol=0, atol=0)
    tensors["norm.state_mean"] = tensors["norm.state_mean"][:3]
    save_file(tensors, str(adapter))
    with pytest.raises(MidasError, match="state normalisation"):
        load_stage1(tmp_path / "bc/policy")
