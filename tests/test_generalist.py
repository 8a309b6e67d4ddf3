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


# -- the state-token layout: one class for every family ---------------------------------------------------------------
SIZES = dict(width=32, backbone_layers=2, heads=2, ffn_width=64, head_width=64, head_layers=1)


def libero_config():
    from midas.config import EnvConfig
    from midas.envs.registry import env_spec

    return GeneralistConfig.for_env(env_spec(EnvConfig(family="libero")), **SIZES)


def test_a_libero_shaped_generalist_reads_114_d_states_and_makes_7_d_chunks(encoder):
    from midas.envs.libero_env import STATE_PARTS

    config = libero_config()
    assert (config.state_dim, config.action_dim, config.chunk_size) == (114, 7, 10)
    assert config.state_tokens == STATE_PARTS and len(config.state_tokens) == 15
    policy = GeneralistPolicy(config, encoder)
    obs = {"state": torch.randn(3, 114), "instruction": ["put both moka pots on the stove"] * 3}
    assert policy.tokens(obs).shape == (3, 16, 32)  # the instruction's token and 15 state tokens
    assert policy.embed(obs).shape == (3, 32)
    assert policy.sample(obs).shape == (3, 10, 7) and policy.noise_shape == (10, 7)
    with pytest.raises(MidasError, match=r"expected \[B, 114\]"):
        policy.embed({"state": torch.zeros(3, 39), "instruction": ["a"] * 3})


def test_the_meta_world_layout_is_the_default_and_the_shipped_checkpoints():
    from midas.config import EnvConfig
    from midas.envs.registry import env_spec
    from midas.policies.folders import DEFAULT_GENERALIST
    from midas.policies.generalist.model import METAWORLD_TOKENS

    assert GeneralistConfig.for_env(env_spec(EnvConfig())) == GeneralistConfig()  # Meta-World pretraining unchanged
    assert GeneralistConfig().state_tokens == METAWORLD_TOKENS and len(METAWORLD_TOKENS) == 7
    assert "state_tokens" not in json.loads((DEFAULT_GENERALIST / "config.json").read_text())["config"]
    assert GeneralistPolicy.load(DEFAULT_GENERALIST).config == GeneralistConfig()


def test_each_family_names_its_shipped_generalist_and_one_not_shipped_is_one_sentence(tmp_path, monkeypatch):
    from midas.envs.registry import FAMILIES
    from midas.policies import folders

    assert set(folders.SHIPPED_GENERALISTS) == set(folders.PRETRAIN_TASKS) == set(FAMILIES)  # every family's
    assert folders.SHIPPED_GENERALISTS == {"metaworld": folders.CHECKPOINTS / "generalist-ml45",
                                           "libero": folders.CHECKPOINTS / "generalist-libero"}
    assert folders.default_generalist("metaworld") == folders.DEFAULT_GENERALIST  # the name kept for old code
    assert folders.policy_folder() == folders.DEFAULT_GENERALIST  # no path and no task: Meta-World's, as before
    shipped = tmp_path / "generalist-libero"
    monkeypatch.setitem(folders.SHIPPED_GENERALISTS, "libero", shipped)  # not shipped yet, wherever this runs
    for flag in ("--base", "--policy"):
        with pytest.raises(MidasError) as error:
            folders.default_generalist("libero", flag)
        assert str(error.value) == (f"midas ships no generalist of the libero family yet (no config.json in"
                                    f" {str(shipped)!r}): expected {flag} a generalist pretrained on its tasks"
                                    " (`midas pretrain --tasks LIBERO-Object,LIBERO-Spatial`).")
    with pytest.raises(MidasError, match=r"^midas ships no generalist of the acme family yet: expected --base a"
                                         r" generalist pretrained on its tasks \(`midas pretrain --tasks TASKS`\)\.$"):
        folders.default_generalist("acme")
    vector = torch.nn.functional.normalize(torch.ones(384), dim=0)
    GeneralistPolicy(libero_config(), InstructionEncoder({"put both moka pots on the stove": vector})).save(shipped)
    assert folders.default_generalist("libero") == shipped  # once it ships, the LIBERO default is its folder
    assert GeneralistPolicy.load(folders.default_generalist("libero")).noise_shape == (10, 7)


def test_a_shipped_generalist_is_named_by_its_family_and_a_bare_default_is_meta_world(tmp_path, monkeypatch):
    from midas.policies import folders

    monkeypatch.setitem(folders.SHIPPED_GENERALISTS, "libero", tmp_path / "generalist-libero")
    for family in ("metaworld", "libero"):
        reference = folders.shipped_reference(family)
        assert folders.reference_family(reference) == family
        assert folders.shipped_folder(reference) == folders.SHIPPED_GENERALISTS[family]
        assert folders.folder_reference(folders.SHIPPED_GENERALISTS[family]) == reference
    assert folders.shipped_reference("metaworld") == "default"  # what folders written before LIBERO's say
    assert folders.shipped_reference("libero") == "default:libero"
    for path in ("../../base", "/runs/bc/policy", "default-base", "default:"):  # paths, not shipped generalists
        assert folders.reference_family(path) is None and folders.shipped_folder(path) is None
    assert folders.folder_reference(tmp_path) is None
    with pytest.raises(MidasError, match=r"^The base 'default:acme' names the shipped generalist of the acme family:"
                                         r" expected one of \['libero', 'metaworld'\]"):
        folders.shipped_folder("default:acme")


def test_the_layout_round_trips_through_save_and_load(tmp_path, encoder):
    policy = GeneralistPolicy(libero_config(), encoder)
    policy.set_state_normalization(torch.linspace(-1, 1, 114), torch.full((114,), 0.5))
    obs = {"state": torch.randn(2, 114), "instruction": ["put both moka pots on the stove"] * 2}
    noise = torch.randn(2, 10, 7)
    policy.save(tmp_path / "ckpt")
    saved = json.loads((tmp_path / "ckpt/config.json").read_text())["config"]["state_tokens"]
    assert saved[0] == ["eef_pos", 0, 3] and saved[-1] == ["articulation", 108, 114]
    loaded = GeneralistPolicy.load(tmp_path / "ckpt", expect_chunk_size=10, expect_action_dim=7)
    assert loaded.config == policy.config
    torch.testing.assert_close(loaded.sample(obs, noise), policy.sample(obs, noise), rtol=0, atol=0)


def test_a_config_without_the_layout_loads_as_meta_world(tmp_path, encoder):
    policy = GeneralistPolicy(SMALL, encoder)
    obs, noise = observation(), torch.randn(4, 10, 4)
    policy.save(tmp_path / "ckpt")
    meta = json.loads((tmp_path / "ckpt/config.json").read_text())
    del meta["config"]["state_tokens"]  # as midas wrote config.json before the field existed
    (tmp_path / "ckpt/config.json").write_text(json.dumps(meta))
    loaded = GeneralistPolicy.load(tmp_path / "ckpt")
    assert loaded.config == SMALL
    torch.testing.assert_close(loaded.sample(obs, noise), policy.sample(obs, noise), rtol=0, atol=0)


@pytest.mark.parametrize("edit, message", [
    (lambda c: c.update(state_tokens=[["hand", 0, 40]]), r"slices 'hand' as \[0, 40\): expected 0 <= start < stop"),
    (lambda c: c.update(state_tokens=[["hand", 0, 4], ["hand", 4, 8]]), "names a token 'hand': expected distinct"),
    (lambda c: c.update(state_tokens=[["a.b", 0, 4]]), "names a token 'a.b'"),
    (lambda c: c.update(state_tokens="hand"), "is not a non-empty list"),
    (lambda c: c.update(state_tokens=[["hand", 0]]), r"holds \[\"hand\", 0\], not a \[name, start, stop\]"),
    (lambda c: (c.pop("state_tokens"), c.update(state_dim=114)), "state_dim 114 and no state_tokens"),
])
def test_a_damaged_layout_is_one_sentence(tmp_path, encoder, edit, message):
    GeneralistPolicy(SMALL, encoder).save(tmp_path / "ckpt")
    meta = json.loads((tmp_path / "ckpt/config.json").read_text())
    edit(meta["config"])
    (tmp_path / "ckpt/config.json").write_text(json.dumps(meta))
    with pytest.raises(MidasError, match=message):
        GeneralistPolicy.load(tmp_path / "ckpt")


def test_a_layout_outside_the_state_is_refused_when_built(encoder):
    with pytest.raises(MidasError, match=r"state_tokens slices 'x' as \[30, 40\).*of its 39-d state"):
        GeneralistPolicy(GeneralistConfig(state_tokens=(("x", 30, 40),)), encoder)
