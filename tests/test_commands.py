"""The command line as dataclasses (midas.commands): help from the field docstrings, shared flags declared once,
`midas config`, and typed calls whose command lines parse back to the same arguments."""

import ast
import json
from pathlib import Path

import pytest

import midas.commands
from midas.cli import main, parse
from midas.commands import Call


def test_help_shows_each_flags_docstring_and_default(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")  # tyro wraps its help to the terminal: no wrap inside the texts looked for
    with pytest.raises(SystemExit) as done:
        main(["rl", "--help"])
    out = capsys.readouterr().out
    assert done.value.code == 0 and "usage: midas rl" in out
    for text in ("--online-env-steps N", "continue the run, finished or not, to N online chunks", "--set SECTION.FIELD=VALUE",
                 "`midas config` lists them all", "--preset STR", "(default: cpu)", "--tensorboard"):
        assert text in out, text


def test_shared_flags_are_declared_once():
    """The flags that mean the same in every command that has them are one field of one dataclass (a flag such as
    --seed or --out is declared again where a command gives it another meaning or default: demos, eval)."""
    tree = ast.parse(Path(midas.commands.__file__).read_text())
    declared: dict[str, list[str]] = {}
    for cls in (node for node in tree.body if isinstance(node, ast.ClassDef)):
        for item in cls.body:
            if isinstance(item, ast.AnnAssign):
                declared.setdefault(item.target.id, []).append(cls.name)
    for flag in ("quiet", "preset", "set", "tensorboard", "resume", "provenance"):
        assert len(declared[flag]) == 1, (flag, declared[flag])
    shared = {"RlArgs", "AdaptArgs", "FilteredBcArgs"}
    for flag in ("task", "out", "reset", "seed"):  # the Stage II commands take these from RunInputs' bases
        assert not shared & set(declared[flag]), flag


def test_config_lists_each_value_with_its_type_range_other_preset_and_docstring(capsys):
    assert main(["config", "--section", "stage2"]) == 0
    out = capsys.readouterr().out
    assert "stage2.warmup_steps=1000  (int; a count >= 0; paper: 10000)" in out
    assert "    W: offline warmup steps (PARL table: BC warmup steps 10,000)." in out
    assert "stage2.hidden=[512,512,512]  (tuple[int, ...]; a non-empty list of layer widths >= 1)" in out
    assert "\nreplay." not in out and "[replay]" not in out
    assert main(["config", "--preset", "paper", "--set", "stage2.tau=0.01", "--section", "stage2"]) == 0
    out = capsys.readouterr().out
    assert "stage2.tau=0.01" in out and "stage2.warmup_steps=10000  (int; a count >= 0; cpu: 1000)" in out
    assert main(["config", "--set", "replay.batch_size=32", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["replay"]["batch_size"] == 32
    assert main(["config", "--set", "stage2.hidden=5"]) == 2  # the same one-sentence refusal as every command's
    assert "Override 'stage2.hidden=5': stage2.hidden is 5: expected a list of integers" in capsys.readouterr().err


def test_every_config_field_has_a_docstring():
    from midas.config import field_docs, get_preset

    assert [f.key for f in field_docs(get_preset("cpu")) if not f.doc] == []


@pytest.mark.parametrize("call, line", [
    (Call("demos", task="door-lock", num=1, seed=0, reset="full", out="r/demos", overwrite=True, quiet=True),
     "midas demos --task door-lock --num 1 --seed 0 --reset full --out r/demos --overwrite --quiet"),
    (Call("rl", task="door-lock", demos="d", reset="full", seed=0, preset="cpu", out="o", quiet=True, base=None,
          set=("stage2.hidden=[32,32]", "stage2.eval_episodes=2"), tensorboard=False),
     "midas rl --task door-lock --demos d --reset full --seed 0 --preset cpu --out o --quiet"
     " --set stage2.hidden=[32,32] --set stage2.eval_episodes=2"),
    (Call("eval", task="door-lock", episodes=2, seed=1000, json="e.json", quiet=True, policy="p"),
     "midas eval --task door-lock --episodes 2 --seed 1000 --json e.json --quiet --policy p"),
    (Call("rl", resume="o", quiet=True), "midas rl --resume o --quiet"),
    (Call("inspect", path="ds"), "midas inspect ds"),
])
def test_a_call_is_the_command_its_command_line_parses_to(call, line):
    assert call.command_line() == line  # what the bench's records and logs show
    assert parse(call.argv()) == call.args()  # ... runs what the call runs
    assert Call.from_json(call.to_json()).args() == call.args()  # and reaches the worker unchanged


def test_a_call_checks_its_options_when_it_is_made():
    with pytest.raises(TypeError, match="has no option 'nope'"):
        Call("rl", nope=1)
    with pytest.raises(TypeError, match="--seed is '1': expected int"):
        Call("rl", seed="1")
