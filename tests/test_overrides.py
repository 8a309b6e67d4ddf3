"""``--set section.field=value``: values are checked against their field's type and range before anything is written."""

import dataclasses
import typing

import pytest

from midas.algos.residual import ResidualAgent
from midas.config import FIELD_RANGES, Config, StageIIConfig, apply_overrides, get_preset
from midas.errors import MidasError
from tests.test_inputs import refused

CPU = get_preset("cpu")


@pytest.mark.parametrize("override, message", [
    ("stage2.candidates=abc", "stage2.candidates is 'abc': expected an integer (int), e.g. 16."),
    ("stage2.candidates=3.0", "stage2.candidates is 3.0: expected an integer (int), e.g. 16."),
    ("replay.batch_size=true", "replay.batch_size is true: expected an integer (int), e.g. 64."),
    ("stage2.tau=fast", "stage2.tau is 'fast': expected a number (float), e.g. 0.05."),
    ("stage2.tau=NaN", "stage2.tau is NaN: expected a number (float), e.g. 0.05."),
    ("stage2.learn_std=1", "stage2.learn_std is 1: expected true or false (bool), e.g. true."),
    ("stage2.hidden=5", "stage2.hidden is 5: expected a list of integers (tuple[int, ...]), e.g. [512, 512, 512]."),
    ("stage2.hidden=[512,\"a\"]", "stage2.hidden is [512, \"a\"]: expected a list of integers"),
    ("stage1.train.betas=[0.9]", "stage1.train.betas is [0.9]: expected a list of 2 numbers (tuple[float, float]),"
                                 " e.g. [0.9, 0.95]."),
])
def test_a_value_of_the_wrong_type_or_shape_is_one_sentence(override, message):
    with pytest.raises(MidasError) as error:
        apply_overrides(CPU, [override])
    assert str(error.value).startswith(f"Override {override!r}: {message}") and "\n" not in str(error.value)


@pytest.mark.parametrize("override, expected", [
    ("stage2.actor_lr=-0.001", "a learning rate >= 0"),
    ("dsrl.temperature_lr=-1", "a learning rate >= 0"),
    ("dice_rl.num_critics=0", "an integer >= 1"),
    ("replay.batch_size=0", "an integer >= 1"),
    ("stage1.train.batch_size=0", "an integer >= 1"),
    ("stage2.elites=0", "an integer >= 1"),
    ("stage2.hidden=[]", "a non-empty list of layer widths >= 1"),
    ("dsrl.hidden=[128,0]", "a non-empty list of layer widths >= 1"),
    ("env.gamma=1.5", "a discount in (0, 1]"),
    ("replay.success_ratio=1.2", "a fraction in [0, 1]"),
    ("stage2.tau=-0.1", "a fraction in [0, 1]"),
    ("stage2.warmup_steps=-1", "a count >= 0"),
    ("stage2.grad_clip=0", "a value > 0"),
])
def test_a_value_out_of_its_fields_range_is_one_sentence(override, expected):
    key, _, raw = override.partition("=")
    with pytest.raises(MidasError) as error:
        apply_overrides(CPU, [override])
    assert str(error.value) == f"Override {override!r}: {key} is {raw.replace(',', ', ')}: expected {expected}."


@pytest.mark.parametrize("override, message", [
    ("stage2.no_such_field=1", "no field 'no_such_field' there; expected one of ["),
    ("nope.x=1", "'nope' is not a config section."),
    ("stage2.hidden.x=1", "'hidden' is not a config section."),
    ("stage2={}", "no field 'stage2' there"),
    ("stage2.tau", "has no '=': expected section.field=value."),
])
def test_an_unknown_key_is_one_sentence(override, message):
    with pytest.raises(MidasError, match=f"^Override {override!r}") as error:
        apply_overrides(CPU, [override])
    assert message in str(error.value)


def test_good_values_take_their_fields_types():
    config = apply_overrides(CPU, ["stage2.tau=1", "stage2.hidden=[16,16]", "stage2.precision=bf16",
                                   "stage2.online_action=\"sample\"", "stage1.train.betas=[0.8,0.9]",
                                   "stage2.clip_targets=true", "pretrain.tasks=1"])
    stage2 = config.stage2
    assert stage2.tau == 1.0 and isinstance(stage2.tau, float)  # an int where a float goes becomes a float
    assert stage2.hidden == (16, 16) and config.stage1.train.betas == (0.8, 0.9)  # JSON lists become the tuples
    assert (stage2.precision, stage2.online_action, stage2.clip_targets) == ("bf16", "sample", True)
    assert config.pretrain.tasks == "1"  # a string field takes the text as written
    assert apply_overrides(CPU, []) == CPU


def test_every_preset_value_lies_in_its_fields_range():
    def fields(section, where):
        for f in dataclasses.fields(section):
            value = getattr(section, f.name)
            if dataclasses.is_dataclass(value):
                yield from fields(value, f"{where}{f.name}.")
            else:
                yield f.name, f"{where}{f.name}", value

    for name in ("paper", "cpu"):
        found = list(fields(get_preset(name), ""))
        for field_name, key, value in found:
            if field_name in FIELD_RANGES:
                assert FIELD_RANGES[field_name][0](value), f"{name}: {key} = {value}"
        assert set(FIELD_RANGES) <= {field_name for field_name, _, _ in found}  # no range for a field that is not


def test_a_saved_config_of_the_wrong_type_is_refused():
    data = CPU.to_dict()
    data["stage2"]["hidden"] = 512
    with pytest.raises(MidasError, match=r"^Field 'hidden' of config section 'config.stage2' is 512: expected a list"
                                         r" of integers \(tuple\[int, ...\]\)\.$"):
        Config.from_dict(data)
    assert typing.get_type_hints(StageIIConfig)["hidden"] == tuple[int, ...]


def test_more_elites_than_ranked_candidates_are_refused():
    small = dict(bottleneck_dim=8, hidden=(16, 16), num_critics=2, candidates=4)
    ResidualAgent(6, (2, 2), StageIIConfig(**small, elites=5))  # 4 samples and the base chunk
    with pytest.raises(MidasError, match=r"stage2.elites is 5: expected at most the 4 ranked PA-RL candidates"
                                         r" \(stage2.candidates\)\."):
        ResidualAgent(6, (2, 2), StageIIConfig(**small, elites=5, parl_base_candidate=False))


@pytest.mark.parametrize("command, override, message", [
    ("rl", "stage2.candidates=abc", "stage2.candidates is 'abc': expected an integer (int), e.g. 16."),
    ("rl", "stage2.hidden=5", "stage2.hidden is 5: expected a list of integers (tuple[int, ...])"),
    ("adapt", "stage2.actor_lr=-1", "stage2.actor_lr is -1: expected a learning rate >= 0."),
    ("bc", "stage1.train.batch_size=0", "stage1.train.batch_size is 0: expected an integer >= 1."),
    ("filtered-bc", "filtered_bc.peak_lr=x", "filtered_bc.peak_lr is 'x': expected a number (float)"),
])
def test_a_bad_override_on_the_command_line_exits_2_and_writes_nothing(command, override, message, door_unlock_demos,
                                                                        tiny_base, tiny_stage1, tmp_path, capsys):
    base = tiny_stage1 if command in ("rl", "filtered-bc") else tiny_base
    argv = [command, "--task", "door-unlock", "--demos", str(door_unlock_demos), "--base", str(base),
            "--out", str(tmp_path / "run"), "--set", override, "--quiet"]
    err = refused(argv, capsys, tmp_path, f"midas {command}: error: Override {override!r}: {message}")
    assert err.count("\n") == 1
    assert not (tmp_path / "run").exists()
