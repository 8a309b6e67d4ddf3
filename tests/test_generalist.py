import json

import pytest
import torch

from midas.errors import MidasError
from midas.policies import BasePolicy, GeneralistConfig, GeneralistPolicy
from midas.policies.language import InstructionEncoder

SMALL = GeneralistConfig(width=32, backbone_layers=2, heads=2, ffn_width=64, head_width=64, head_layers=1)


@pytest.fixture(scope="module")
def encoder():
    return InstructionEncoder()  # loads all-MiniLM-L6-v2 once for the module


def observation(batch=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"state": torch.randn(batch, 39, generator=g), "instruction": ["lock the door", "open the drawer"] * (batch // 2)}


def test_protocol_and_shapes(encoder):
    policy = GeneralistPolicy(SMALL, encoder)
    assert isinstance(policy, BasePolicy)
    obs = observation()
    assert policy.embed(obs).shape == (4, 32)
    assert policy.sample(obs).shape == (4, 10, 4)
    assert policy.noise_shape == (10, 4)


def test_instructions_are_embedded_once_and_distinguished(encoder):
    policy = GeneralistPolicy(SMALL, encoder)
    obs = observation()
    same_state = {"state": obs["state"][:1].repeat(2, 1), "instruction": ["lock the door", "unlock the door"]}
    embedding = policy.embed(same_state)
    assert not torch.allclose(embedding[0], embedding[1])
    assert {"lock the door", "unlock the door"} <= set(encoder.cache)


def test_flow_matching_loss_falls_on_a_tiny_batch(encoder):
    torch.manual_seed(0)
    policy = GeneralistPolicy(SMALL, encoder)
    batch = {"obs": observation(), "chunk": torch.rand(4, 10, 4) * 2 - 1}
    optimizer = torch.optim.Adam(policy.parameters(), lr=3e-3)
    losses = []
    for _ in range(300):
        loss = policy.loss(batch, flow_samples=16)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert sum(losses[-20:]) / 20 < 0.7 * sum(losses[:20]) / 20


def test_sampling_with_fixed_noise_is_deterministic_and_steered_by_it(encoder):
    policy = GeneralistPolicy(SMALL, encoder)
    obs = observation()
    noise = torch.randn(4, 10, 4)
    torch.testing.assert_close(policy.sample(obs, noise), policy.sample(obs, noise))
    assert not torch.allclose(policy.sample(obs, noise), policy.sample(obs, -noise))
    with pytest.raises(MidasError, match="Noise has shape"):
        policy.sample(obs, torch.randn(4, 4))


def test_save_load_gives_identical_actions(tmp_path, encoder):
    policy = GeneralistPolicy(SMALL, encoder)
    policy.set_state_normalization(torch.full((39,), 0.5), torch.full((39,), 2.0))
    obs, noise = observation(), torch.randn(4, 10, 4)
    expected = policy.sample(obs, noise)
    policy.save(tmp_path / "ckpt")
    loaded = GeneralistPolicy.load(tmp_path / "ckpt", expect_chunk_size=10, expect_action_dim=4)
    torch.testing.assert_close(loaded.sample(obs, noise), expected, rtol=0, atol=0)
    assert loaded.encoder._model is None  # cached instruction embeddings came with the checkpoint


def test_mismatched_or_corrupt_checkpoints_are_refused(tmp_path, encoder):
    GeneralistPolicy(SMALL, encoder).save(tmp_path / "ckpt")
    with pytest.raises(MidasError, match="chunk_size 10: expected 8"):
        GeneralistPolicy.load(tmp_path / "ckpt", expect_chunk_size=8)
    with pytest.raises(MidasError, match="action_dim 4: expected 7"):
        GeneralistPolicy.load(tmp_path / "ckpt", expect_action_dim=7)
    meta = json.loads((tmp_path / "ckpt/config.json").read_text())
    meta["config"]["width"] = 64  # config no longer matches the weights
    (tmp_path / "ckpt/config.json").write_text(json.dumps(meta))
    with pytest.raises(MidasError, match="do not match its config"):
        GeneralistPolicy.load(tmp_path / "ckpt")
    (tmp_path / "ckpt/model.safetensors").write_bytes(b"not safetensors")
    meta["config"]["width"] = 32
    (tmp_path / "ckpt/config.json").write_text(json.dumps(meta))
    with pytest.raises(MidasError, match="Cannot read"):
        GeneralistPolicy.load(tmp_path / "ckpt")
    with pytest.raises(MidasError, match="No config.json"):
        GeneralistPolicy.load(tmp_path / "missing")


def test_bad_observation_shapes(encoder):
    policy = GeneralistPolicy(SMALL, encoder)
    with pytest.raises(MidasError, match=r"expected \[B, 39\]"):
        policy.embed({"state": torch.zeros(2, 38), "instruction": ["a", "b"]})
    with pytest.raises(MidasError, match="one per state"):
        policy.embed({"state": torch.zeros(2, 39), "instruction": ["a"]})
