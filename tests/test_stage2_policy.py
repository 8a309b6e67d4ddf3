"""A finished Stage II run's ``policy/`` (midas.algos.stage2_policy), loaded through the policy registry, acts as the
run's final evaluation did; a policy whose weights or base are not what it says is refused with one sentence."""

import json
import shutil
import subprocess
import sys

import pytest
import torch
from safetensors.torch import load_file, save_file

from midas.algos.stage2_policy import ACTOR_FILE, AdaptedPolicy
from midas.cli import main
from midas.errors import MidasError
from midas.evaluation import EVAL_SEED_OFFSET, evaluate
from midas.policies import GeneralistPolicy
from midas.policies.loading import LOADERS, _resolve, load_policy, policy_meta, register_loader
from tests.test_baselines import agent_config
from tests.test_inputs import refused
from tests.test_stage2 import make_run

# each agent's tiny run, and the base it sits on (a copy in the run's tree, so that it can be moved or changed);
# acting depends on the config: MiDAS's trust region, DICE-RL's state with the proprioceptive values
RUNS = {"midas": ("generalist", dict(trust_region=0.05)), "dice-rl": ("stage1", dict(proprio_state=True)),
        "dsrl": ("generalist", {})}


@pytest.fixture(scope="module", params=sorted(RUNS))
def finished(request, tiny_base, tiny_stage1, door_unlock_demo, tmp_path_factory):
    """(root, the Stage2Run) of a finished tiny run of one agent in ROOT/run, on its base in ROOT/base."""
    algorithm = request.param
    kind, stage2 = RUNS[algorithm]
    root = tmp_path_factory.mktemp(algorithm)
    shutil.copytree(tiny_base if kind == "generalist" else tiny_stage1 / "policy", root / "base")
    run = make_run(root / "base", door_unlock_demo, root / "run", agent_config(algorithm, **stage2), seed=2)
    run.train()
    return root, run


def chunks(policy, demo, noise):
    obs = {"state": torch.from_numpy(demo.states[:8]), "instruction": [demo.instruction] * 8}
    return policy.sample(obs, noise)


def test_a_finished_run_is_a_policy_that_reproduces_its_final_evaluation(finished, door_unlock_demo):
    root, run = finished
    meta = policy_meta(root / "run")
    assert meta["type"] == "midas-stage2" and meta["algorithm"] == run.config.stage2.algorithm
    assert meta["base"] == "../../base" and meta["chunk_shape"] == [10, 4] and meta["tasks"] == ["door-unlock"]
    section = {"midas": "stage2", "dice-rl": "dice_rl", "dsrl": "dsrl"}[meta["algorithm"]]
    assert meta["config"] == {section: json.loads(json.dumps(run.config.to_dict()[section]))}
    assert meta["proprio_state"] == run.config.stage2.proprio_state
    assert sorted(p.name for p in (root / "run/policy").iterdir()) == [ACTOR_FILE, "config.json"]  # no pickle
    for path in (root / "run", root / "run/policy"):  # a run folder or its policy/
        loaded = load_policy(path)
        assert isinstance(loaded, AdaptedPolicy) and loaded.deterministic
        noise = torch.randn(8, 10, 4, generator=torch.Generator().manual_seed(0))
        expected = chunks(run.policy(), door_unlock_demo, noise)  # how the run's evaluations act
        torch.testing.assert_close(chunks(loaded, door_unlock_demo, noise), expected, rtol=0, atol=0)
        assert not torch.equal(chunks(run.base.policy, door_unlock_demo, noise), expected)  # the agent acts
    final = json.loads((root / "run/final_eval.json").read_text())
    result = evaluate(loaded, "door-unlock", run.config.stage2.eval_episodes, run.reset, quiet=True,
                      seed=EVAL_SEED_OFFSET + run.seed, env_config=run.config.env)
    assert (result.successes, result.lengths) == (final["successes"], final["lengths"])


def test_midas_eval_evaluates_a_finished_run_as_its_final_evaluation(finished, tmp_path, capsys):
    root, run = finished
    out = tmp_path / "eval.json"
    assert main(["eval", "--policy", str(root / "run"), "--task", "door-unlock", "--episodes", "2", "--reset", "fixed",
                 "--seed", str(EVAL_SEED_OFFSET + run.seed), "--max-steps", "50", "--json", str(out), "--quiet"]) == 0
    final, result = json.loads((root / "run/final_eval.json").read_text()), json.loads(out.read_text())
    for key in ("reset", "seed", "episodes", "successes", "lengths", "success_rate"):
        assert result[key] == final[key], key


@pytest.fixture
def copy(finished, tmp_path):
    """A copy of the finished run and its base, to break."""
    shutil.copytree(finished[0], tmp_path / "tree")
    return tmp_path / "tree"


def refused_load(path, *fragments):
    with pytest.raises(MidasError) as error:
        load_policy(path)
    assert all(f in str(error.value) for f in fragments) and "\n" not in str(error.value), str(error.value)


@pytest.mark.parametrize("fault, message", [
    ("missing", "is missing: expected the safetensors actor of a Stage II policy beside its config.json."),
    ("corrupt", "): expected the safetensors actor of a Stage II policy."),
    ("other tensors", "(other tensor names): expected the file written with its config.json."),
    ("other shapes", "do not fit the policy's config (a tensor of another shape)"),
])
def test_missing_or_corrupt_weights_are_one_sentence(copy, tmp_path, capsys, fault, message):
    policy = copy / "run/policy"
    weights = policy / ACTOR_FILE
    if fault == "missing":
        weights.unlink()
    elif fault == "corrupt":
        weights.write_bytes(weights.read_bytes()[:200])
    elif fault == "other tensors":
        save_file({"actor.nothing": torch.zeros(3)}, str(weights))
    else:  # the config names other widths than the weights have
        meta = json.loads((policy / "config.json").read_text())
        (section, settings), = meta["config"].items()
        settings["hidden"] = [8] * len(settings["hidden"])
        (policy / "config.json").write_text(json.dumps(meta))
    refused_load(copy / "run", repr(str(weights)), message)
    assert main(["eval", "--policy", str(copy / "run"), "--task", "door-unlock", "--episodes", "1", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_a_base_that_moved_or_changed_is_refused(copy, tmp_path):
    shutil.copytree(copy, tmp_path / "moved")  # run and base moved together: the relative reference still holds
    assert isinstance(load_policy(tmp_path / "moved/run"), AdaptedPolicy)
    (copy / "base").rename(copy / "elsewhere")
    refused_load(copy / "run", f"The base policy of {str(copy / 'run/policy')!r} is missing: no policy at"
                               f" {str((copy / 'base').resolve())!r} ('../../base' from the policy folder)")
    (copy / "elsewhere").rename(copy / "base")
    weights = next((copy / "base").glob("*.safetensors"))  # the generalist's model or the Stage I adapters
    tensors = load_file(str(weights))
    name = sorted(tensors)[0]
    tensors[name] = tensors[name] + 1.0
    save_file(tensors, str(weights))
    refused_load(copy / "run", f"The base policy at {str((copy / 'base').resolve())!r} is not the one"
                               f" {str(copy / 'run/policy')!r} was trained on: expected weights with fingerprint")


@pytest.mark.parametrize("family, reference", [("metaworld", "default"), ("libero", "default:libero")])
def test_a_shipped_base_is_named_by_its_family_and_loads_back(finished, door_unlock_demo, tmp_path, monkeypatch,
                                                              family, reference):
    from midas.algos.stage2_policy import save_stage2_policy
    from midas.policies import folders

    root, run = finished
    monkeypatch.setitem(folders.SHIPPED_GENERALISTS, family, root / "base")  # standing in for the shipped one
    save_stage2_policy(tmp_path / "policy", run.agent, run.config, run.base.policy, run.base_sha256, {})
    assert policy_meta(tmp_path / "policy")["base"] == reference  # by name: valid wherever midas is installed
    noise = torch.randn(8, 10, 4, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(chunks(load_policy(tmp_path / "policy"), door_unlock_demo, noise),
                               chunks(run.policy(), door_unlock_demo, noise), rtol=0, atol=0)


def test_an_old_default_base_is_the_meta_world_generalist(copy, tmp_path, monkeypatch):
    from midas.policies import folders

    config = copy / "run/policy/config.json"
    meta = json.loads(config.read_text())
    config.write_text(json.dumps(meta | {"base": "default"}))  # as Stage II folders were written before LIBERO's
    monkeypatch.setitem(folders.SHIPPED_GENERALISTS, "libero", copy / "base")  # LIBERO's does not make it LIBERO's
    refused_load(copy / "run", f"The base policy at {str(folders.DEFAULT_GENERALIST)!r} is not the one")
    monkeypatch.setitem(folders.SHIPPED_GENERALISTS, "metaworld", copy / "base")
    assert isinstance(load_policy(copy / "run"), AdaptedPolicy)
    config.write_text(json.dumps(meta | {"base": "default:libero"}))
    monkeypatch.setitem(folders.SHIPPED_GENERALISTS, "libero", tmp_path / "absent")  # a LIBERO one gone since
    refused_load(copy / "run", f"is missing: no policy at {str(tmp_path / 'absent')!r} ('default:libero' from the"
                               " policy folder)")


def test_an_unfinished_run_is_not_a_policy(copy):
    shutil.rmtree(copy / "run/policy")  # as before the run finished: only the run's own config.json
    refused_load(copy / "run", f"{str(copy / 'run/config.json')!r} names no policy type: expected a policy folder, or"
                               " a run folder of midas pretrain, bc, rl, adapt or filtered-bc that has finished.")


def test_a_stage2_policy_is_not_a_base(finished, door_unlock_demos, tmp_path, capsys):
    root, _ = finished
    refused(["rl", "--task", "door-unlock", "--demos", str(door_unlock_demos), "--base", str(root / "run"),
             "--out", str(tmp_path / "rl"), "--quiet"], capsys, tmp_path,
            f"--base {str(root / 'run')!r} holds a policy of type 'midas-stage2': expected a generalist checkpoint"
            " (the shipped one, or midas pretrain's) or a Stage I policy (a midas bc run folder).")


def test_the_registry_loads_by_type_and_takes_external_types(tiny_base, tmp_path, monkeypatch):
    for loader in LOADERS.values():  # every built-in loader names a function that exists
        assert callable(_resolve(loader))
    loaded = load_policy(tiny_base)
    assert isinstance(loaded, GeneralistPolicy) and loaded.source_folder == tiny_base.resolve()
    (tmp_path / "ext").mkdir()
    (tmp_path / "ext/config.json").write_text(json.dumps({"type": "acme-vla"}))
    with pytest.raises(MidasError, match=r"holds a policy of type 'acme-vla': expected one of \['midas-generalist',"
                                         r" 'midas-stage1', 'midas-stage2'\]\."):
        load_policy(tmp_path / "ext")

    class External:
        def __init__(self, folder):
            self.folder = folder

    monkeypatch.setitem(LOADERS, "acme-vla", None)
    register_loader("acme-vla", External)
    loaded = load_policy(tmp_path / "ext")
    assert isinstance(loaded, External) and loaded.folder == tmp_path / "ext"


def test_the_policy_layer_does_not_import_the_algorithms_or_the_cli():
    code = ("import sys, midas.policies, midas.policies.loading, midas.inputs; "
            "print(sorted(m for m in sys.modules if m.startswith(('midas.algos', 'midas.cli', 'peft'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
