import json
import subprocess
import sys

import pytest

from midas.cli import main
from midas.data.episodes import read_episodes


def test_demos_end_to_end(tmp_path, capsys):
    out = tmp_path / "demos"
    assert main(["demos", "--task", "door-unlock", "--num", "2", "--seed", "3", "--reset", "near:0.02",
                 "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "kept 2 successful demonstration(s) of door-unlock out of" in printed
    episodes = read_episodes(out)
    assert len(episodes) == 2 and all(ep.success for ep in episodes)
    assert {ep.reset["kind"] for ep in episodes} == {"near"}
    assert main(["inspect", str(out)]) == 0


def test_recovery_demos_record_their_noise(tmp_path, capsys):
    out = tmp_path / "demos"
    assert main(["demos", "--task", "door-unlock", "--reset", "fixed", "--noise-std", "0.1", "--out", str(out),
                 "--quiet"]) == 0
    collection = json.loads((out / "meta" / "info.json").read_text())["midas"]["collection"]
    assert collection["noise_std"] == 0.1 and collection["noise_label"] == "expert"
    assert main(["inspect", str(out)]) == 0
    assert '"noise_label": "expert"' in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--task", "door-lok"], "did you mean 'door-lock'"),
    (["--task", "door-lock", "--num", "0"], "--num is 0"),
    (["--task", "door-lock", "--reset", "near"], "Bad reset spec"),
    (["--task", "door-lock", "--seed", "-1"], "--seed is -1"),
    (["--task", "door-lock", "--noise-std", "-0.1"], "noise std is -0.1"),
])
def test_demo_bad_input_is_one_sentence_and_writes_nothing(tmp_path, capsys, args, message):
    out = tmp_path / "demos"
    assert main(["demos", *args, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_unwritable_output(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["demos", "--task", "door-lock", "--out", str(blocker / "demos"), "--quiet"]) == 2
    assert "Cannot write to folder" in capsys.readouterr().err


def test_inspect_bad_folder(tmp_path, capsys):
    (tmp_path / "ds").mkdir()
    assert main(["inspect", str(tmp_path / "ds")]) == 2
    assert "no meta/info.json" in capsys.readouterr().err


def test_envs_lists_tasks_and_splits(capsys):
    assert main(["envs", "--split", "ML45-test"]) == 0
    out = capsys.readouterr().out
    assert "lock the door" in out and "ML10-test (5)" in out


def test_envs_lists_libero_without_importing_it(capsys):
    from tests.test_libero_env import HAS_LIBERO

    imported = "libero" in sys.modules
    assert main(["envs"]) == 0
    out = capsys.readouterr().out
    assert "Meta-World (installed)" in out and "lock the door (turn the door lock to locked;" in out
    state = "installed" if HAS_LIBERO else "not installed here: `bash scripts/setup_libero.sh` installs it"
    assert f"LIBERO (the optional libero extra, {state})" in out
    assert "put both moka pots on the stove\n" in out and "LIBERO-Object (10): libero-object-0," in out
    assert ("libero" in sys.modules) == imported  # listed from midas's own table, not from LIBERO
    assert main(["envs", "--split", "LIBERO-Spatial,libero-10-8", "--json"]) == 0
    listing = json.loads(capsys.readouterr().out)
    assert list(listing["tasks"]) == [f"libero-spatial-{i}" for i in range(10)] + ["libero-10-8"]
    assert listing["tasks"]["libero-10-8"] == {"family": "libero", "instruction": "put both moka pots on the stove",
                                               "paraphrases": []}
    assert listing["families"] == {"libero": {"title": "LIBERO", "extra": "libero", "installed": HAS_LIBERO}}


def test_every_subcommand_has_help():
    for command in ([], ["envs"], ["demos"], ["inspect"]):
        result = subprocess.run([sys.executable, "-m", "midas.cli", *command, "--help"], capture_output=True, text=True)
        assert result.returncode == 0 and "usage: midas" in result.stdout


def test_bc_and_eval_end_to_end(tmp_path, tiny_base, capsys):
    demos = tmp_path / "demos"
    assert main(["demos", "--task", "door-unlock", "--num", "2", "--reset", "fixed", "--out", str(demos), "--quiet"]) == 0
    run = tmp_path / "bc"
    assert main(["bc", "--task", "door-unlock", "--demos", str(demos), "--num-demos", "1", "--base", str(tiny_base),
                 "--steps", "5", "--out", str(run), "--quiet"]) == 0
    assert (run / "policy" / "adapter.safetensors").exists() and (run / "loss.png").exists()
    result = tmp_path / "eval.json"
    assert main(["eval", "--policy", str(run), "--task", "door-unlock", "--episodes", "2", "--reset", "fixed",
                 "--max-steps", "20", "--json", str(result), "--quiet"]) == 0
    data = json.loads(result.read_text())
    assert data["episodes"] == 2 and len(data["successes"]) == 2 and data["lengths"] == [20, 20]
    assert "door-unlock: success" in capsys.readouterr().out
    # each writes the provenance of the command that made it: its exact command line, start and end
    assert data["provenance"]["command"].startswith("midas eval --policy ") and data["provenance"]["finished"]
    assert data["max_steps"] == 20 and data["policy"] == str(run) and data["execute_steps"] == 10
    # a receding horizon: 3 of each chunk's 10 actions executed, the setting kept in the JSON
    assert main(["eval", "--policy", str(run), "--task", "door-unlock", "--episodes", "1", "--reset", "fixed",
                 "--max-steps", "7", "--execute", "3", "--json", str(result), "--quiet"]) == 0
    data = json.loads(result.read_text())
    assert data["execute_steps"] == 3 and data["lengths"] == [7]
    meta = json.loads((run / "policy" / "config.json").read_text())
    assert meta["provenance"]["command"].startswith("midas bc --task door-unlock")


@pytest.mark.parametrize("argv, message", [
    (["bc", "--task", "door-lock", "--demos", "{demos}", "--out", "{tmp}/bc"], "expected only 'door-lock'"),
    (["bc", "--task", "door-unlock", "--demos", "{demos}", "--num-demos", "3", "--out", "{tmp}/bc"], "--num-demos is 3"),
    (["bc", "--task", "door-unlock", "--demos", "{tmp}/missing", "--out", "{tmp}/bc"], "missing"),
    (["eval", "--policy", "{tmp}/nothing", "--task", "door-unlock"], "No policy at"),
    (["eval", "--policy", "{base}", "--task", "door-unlok"], "did you mean 'door-unlock'"),
])
def test_bc_and_eval_bad_input(tmp_path, tiny_base, capsys, argv, message):
    demos = tmp_path / "demos"
    assert main(["demos", "--task", "door-unlock", "--num", "1", "--reset", "fixed", "--out", str(demos), "--quiet"]) == 0
    capsys.readouterr()
    argv = [a.format(demos=demos, tmp=tmp_path, base=tiny_base) for a in argv]
    assert main([*argv, "--quiet"] if argv[0] == "bc" else argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bc").exists()


@pytest.fixture(scope="module")
def libero_demos(tmp_path_factory):
    """A dataset claiming one demonstration of libero-10-0 (random 114-d states, 7-d actions): what the checks before
    any LIBERO env is built see (no libero extra needed)."""
    import numpy as np

    from midas.data.episodes import Episode, write_episodes
    from midas.envs.libero_tasks import get_task

    rng = np.random.default_rng(0)
    episode = Episode(task="libero-10-0", instruction=get_task("libero-10-0").instruction,
                      states=rng.normal(size=(21, 114)), actions=rng.uniform(-1, 1, size=(20, 7)),
                      successes=np.arange(20) == 19, source="scripted_expert")
    folder = tmp_path_factory.mktemp("libero") / "demos"
    write_episodes(folder, [episode])
    return folder


GENERALIST_ON_LIBERO = ("takes 39-d states and makes chunks of shape (10, 4): expected 114-d states and chunks of"
                        " shape (10, 7) for 'libero-10-0', a task of the libero family")
NO_LIBERO_GENERALIST = ("midas ships no generalist of the libero family yet (no config.json in {folder!r}): expected"
                        " {flag} a generalist pretrained on its tasks (`midas pretrain --tasks"
                        " LIBERO-Object,LIBERO-Spatial`).")


@pytest.mark.parametrize("argv, message", [
    (["demos", "--task", "libero-10-0", "--reset", "near:0.02", "--out", "{tmp}/out"], "is not a LIBERO reset"),
    (["demos", "--task", "libero-10-10", "--out", "{tmp}/out"], "Unknown task 'libero-10-10': expected a Meta-World"),
    (["bc", "--task", "libero-10-0", "--demos", "{demos}", "--out", "{tmp}/out"], NO_LIBERO_GENERALIST),
    (["bc", "--task", "libero-10-0", "--demos", "{demos}", "--base", "{meta_world}", "--out", "{tmp}/out"],
     "--base {meta_world} " + GENERALIST_ON_LIBERO),
    (["bc", "--task", "libero-10-0", "--demos", "{demos}", "--set", "env.family=metaworld", "--out", "{tmp}/out"],
     "env.family is 'metaworld' but 'libero-10-0' is a task of the 'libero' family"),
    (["eval", "--task", "libero-10-0", "--json", "{tmp}/out/eval.json"], NO_LIBERO_GENERALIST),
    (["eval", "--policy", "{meta_world}", "--task", "libero-10-0", "--json", "{tmp}/out/eval.json"],
     "--policy {meta_world} " + GENERALIST_ON_LIBERO),
    (["rl", "--task", "libero-10-0", "--demos", "{demos}", "--out", "{tmp}/out"], NO_LIBERO_GENERALIST),
    (["rl", "--task", "libero-10-0", "--demos", "{demos}", "--base", "{meta_world}", "--out", "{tmp}/out"],
     "--base {meta_world} " + GENERALIST_ON_LIBERO),
    (["rl", "--task", "libero-10-0", "--demos", "{demos}", "--reset", "fixed:50", "--out", "{tmp}/out"],
     "Reset 'fixed:50' is not a LIBERO reset"),
    (["adapt", "--task", "libero-10-0", "--out", "{tmp}/out"], NO_LIBERO_GENERALIST),
    (["adapt", "--task", "libero-10-0", "--base", "{meta_world}", "--out", "{tmp}/out"],
     "--base {meta_world} " + GENERALIST_ON_LIBERO),
    (["bench", "--tasks", "LIBERO-10", "--out", "{tmp}/out", "--runs", "{tmp}/out/runs"], NO_LIBERO_GENERALIST),
    (["bench", "--tasks", "door-lock,libero-10-0", "--out", "{tmp}/out", "--runs", "{tmp}/out/runs"],
     NO_LIBERO_GENERALIST),  # each task on its family's default: Meta-World's fits door-lock, LIBERO has none
    (["bench", "--tasks", "LIBERO-10", "--base", "{meta_world}", "--out", "{tmp}/out", "--runs", "{tmp}/out/runs"],
     "--base {meta_world} " + GENERALIST_ON_LIBERO),
])
def test_libero_tasks_reach_every_command_and_a_meta_world_policy_is_refused(tmp_path, libero_demos, capsys,
                                                                             monkeypatch, argv, message):
    """The task name picks the LIBERO family in demos, bc, eval, rl and bench: its resets parse; with no --base the
    default is LIBERO's shipped generalist, refused in one sentence while midas ships none (here: a folder holding
    none), and the Meta-World generalist given as --base is refused in one sentence, before anything is written or
    any LIBERO env is built."""
    from midas.policies import folders

    absent = tmp_path / "generalist-libero"
    monkeypatch.setitem(folders.SHIPPED_GENERALISTS, "libero", absent)
    meta_world = str(folders.DEFAULT_GENERALIST)
    argv = [a.format(demos=libero_demos, tmp=tmp_path, meta_world=meta_world) for a in argv]
    assert main([*argv, "--quiet"]) == 2
    err = capsys.readouterr().err
    flag = "--policy" if argv[0] == "eval" else "--base"
    assert message.format(folder=str(absent), flag=flag, meta_world=meta_world) in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists() and not absent.exists()


def test_from_scratch_takes_the_state_tokens_of_the_tasks_family(tmp_path, libero_demos):
    """--from-scratch on LIBERO demonstrations builds the generalist's architecture for LIBERO's 114-d state and
    7-d actions (its state tokens, its instruction embedding from the shipped LIBERO generalist's cache)."""
    from midas.policies import GeneralistPolicy

    out = tmp_path / "scratch"
    assert main(["bc", "--task", "libero-10-0", "--demos", str(libero_demos), "--from-scratch", "--steps", "3",
                 "--out", str(out), "--quiet"]) == 0
    policy = GeneralistPolicy.load(out / "policy")
    assert policy.config.state_dim == 114 and policy.noise_shape == (10, 7)
    assert [name for name, _, _ in policy.config.state_tokens][:5] == ["eef_pos", "eef_rot6d", "gripper",
                                                                      "arm_joints", "object_0"]


@pytest.fixture(scope="module")
def libero_base(tmp_path_factory):
    """A tiny untrained LIBERO generalist (114-d states, chunks of 10 x 7, LIBERO's state tokens), its instruction's
    embedding cached (a random unit vector: no language model is loaded)."""
    import torch

    from midas.config import EnvConfig
    from midas.envs.libero_tasks import get_task
    from midas.envs.registry import env_spec
    from midas.policies import GeneralistConfig, GeneralistPolicy
    from midas.policies.language import InstructionEncoder

    config = GeneralistConfig.for_env(env_spec(EnvConfig(family="libero")), width=32, backbone_layers=2, heads=2,
                                      ffn_width=64, head_width=64, head_layers=1)
    vector = torch.nn.functional.normalize(torch.randn(384, generator=torch.Generator().manual_seed(0)), dim=0)
    policy = GeneralistPolicy(config, InstructionEncoder({get_task("libero-10-0").instruction: vector}))
    folder = tmp_path_factory.mktemp("libero-base") / "policy"
    policy.save(folder)
    return folder


LIBERO_GENERALIST_ON_METAWORLD = ("takes 114-d states and makes chunks of shape (10, 7): expected 39-d states and"
                                  " chunks of shape (10, 4) for {task!r}, a task of the metaworld family")


def test_a_libero_generalist_is_a_base_on_libero_tasks(tmp_path, libero_base, libero_demos, capsys):
    """midas bc clones on it, and rl's and bench's checks take it (they would go on to build LIBERO envs)."""
    from midas.algos.online import check_stage2
    from midas.bench import BenchConfig, validate
    from midas.cli import _check_policy_fits, _config
    from midas.policies.loading import load_policy

    out = tmp_path / "bc"
    assert main(["bc", "--task", "libero-10-0", "--demos", str(libero_demos), "--base", str(libero_base),
                 "--steps", "2", "--out", str(out), "--quiet"]) == 0
    stage1 = load_policy(out)
    assert stage1.noise_shape == (10, 7)
    config = _config("cpu", [], "libero-10-0")
    for base in (libero_base, out):  # midas rl's checks, on the generalist and on pi_base^K
        policy = load_policy(base)
        _check_policy_fits(policy, f"--base {base}", "libero-10-0", config)
        check_stage2(policy, config)
    validate(BenchConfig(tasks=["libero-10-0", "libero-10-3"], methods=["zero-shot", "bc", "midas"], seeds=[0],
                         out=tmp_path / "bench", runs=tmp_path / "runs", base=str(libero_base)))


def test_a_shipped_libero_generalist_is_the_default_base_of_libero_tasks(tmp_path, libero_base, libero_demos,
                                                                        monkeypatch):
    """Once midas ships a LIBERO generalist (here: the tiny one standing in for it), bc, rl, adapt, eval and bench on a
    LIBERO task with no --base take it, Meta-World tasks keep Meta-World's, and Stage I names it "default:libero"."""
    from midas.algos.online import check_stage2
    from midas.bench import BenchConfig, validate
    from midas.cli import _check_policy_fits, _config
    from midas.inputs import base_or_default, policy_fingerprint
    from midas.policies import folders
    from midas.policies.loading import load_policy
    from midas.policies.stage1_policy import stage1_base

    monkeypatch.setitem(folders.SHIPPED_GENERALISTS, "libero", libero_base)
    assert base_or_default(None, "libero-10-0") == libero_base
    assert base_or_default(None, "door-lock") == folders.DEFAULT_GENERALIST
    assert base_or_default("elsewhere", "libero-10-0") == "elsewhere"
    out = tmp_path / "bc"
    assert main(["bc", "--task", "libero-10-0", "--demos", str(libero_demos), "--steps", "2", "--out", str(out),
                 "--quiet"]) == 0
    meta = json.loads((out / "policy/config.json").read_text())
    assert meta["base"] == "default:libero" and stage1_base(out / "policy", meta) == libero_base
    assert json.loads((out / "run.json").read_text())["base_sha256"] == policy_fingerprint(libero_base)
    assert load_policy(out).noise_shape == (10, 7)
    config = _config("cpu", [], "libero-10-0")
    policy = load_policy(base_or_default(None, "libero-10-0"))  # midas rl's and adapt's checks with no --base
    _check_policy_fits(policy, "--base the shipped generalist", "libero-10-0", config)
    check_stage2(policy, config)
    validate(BenchConfig(tasks=["door-lock", "libero-10-0"], methods=["zero-shot", "bc", "midas"], seeds=[0],
                         out=tmp_path / "bench", runs=tmp_path / "runs"))  # each task on its family's generalist


def test_stage1_on_the_shipped_meta_world_generalist_still_names_it_default(tmp_path, tiny_base, door_unlock_demos,
                                                                            monkeypatch):
    from midas.policies import folders
    from midas.policies.loading import load_policy

    monkeypatch.setitem(folders.SHIPPED_GENERALISTS, "metaworld", tiny_base)  # standing in for the shipped one
    out = tmp_path / "bc"
    assert main(["bc", "--task", "door-unlock", "--demos", str(door_unlock_demos), "--steps", "2", "--out", str(out),
                 "--quiet"]) == 0
    assert json.loads((out / "policy/config.json").read_text())["base"] == "default"  # as before LIBERO's
    assert load_policy(out).noise_shape == (10, 4)


@pytest.mark.parametrize("argv, task", [
    (["bc", "--task", "door-unlock", "--demos", "{demos}", "--base", "{base}", "--out", "{tmp}/out"], "door-unlock"),
    (["eval", "--policy", "{base}", "--task", "door-lock", "--json", "{tmp}/out/eval.json"], "door-lock"),
    (["rl", "--task", "door-unlock", "--demos", "{demos}", "--base", "{base}", "--out", "{tmp}/out"], "door-unlock"),
    (["adapt", "--task", "door-unlock", "--base", "{base}", "--out", "{tmp}/out"], "door-unlock"),
    (["bench", "--tasks", "ML45-test", "--base", "{base}", "--out", "{tmp}/out", "--runs", "{tmp}/out/runs"],
     "bin-picking"),
])
def test_a_libero_generalist_is_refused_on_a_meta_world_task(tmp_path, libero_base, door_unlock_demos, capsys, argv,
                                                             task):
    argv = [a.format(demos=door_unlock_demos, base=libero_base, tmp=tmp_path) for a in argv]
    assert main([*argv, "--quiet"]) == 2
    err = capsys.readouterr().err
    what = "--policy" if argv[0] == "eval" else "--base"
    assert f"{what} {libero_base} " + LIBERO_GENERALIST_ON_METAWORLD.format(task=task) in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


TINY_ADAPT = ["env.max_episode_steps=50", "replay.batch_size=8", "stage1.train.steps=5", "stage2.bottleneck_dim=8",
              "stage2.hidden=[16,16,16]", "stage2.num_critics=2", "stage2.candidates=4", "stage2.elites=2",
              "stage2.parl_steps=2", "stage2.critic_updates_per_step=1", "stage2.actor_updates_per_step=1",
              "stage2.warmup_env_steps=5", "stage2.warmup_steps=2", "stage2.warmup_updates=1",
              "stage2.online_env_steps=5", "stage2.eval_every=100", "stage2.eval_episodes=2",
              "stage2.curve_eval_episodes=2"]


def test_adapt_end_to_end_and_resume(tmp_path, tiny_base, capsys):
    out = tmp_path / "adapt"
    argv = ["adapt", "--task", "door-unlock", "--demos", "1", "--reset", "fixed", "--base", str(tiny_base),
            "--out", str(out), "--quiet"] + [a for s in TINY_ADAPT for a in ("--set", s)]
    assert main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["demos"] == 1 and summary["episodes"] == 2
    assert (out / "stage2" / "learning_curve.png").exists() and (out / "stage1" / "eval.json").exists()
    capsys.readouterr()
    assert main(argv) == 2  # the folder exists: a new run is refused...
    assert "--resume" in capsys.readouterr().err
    assert main(["adapt", "--resume", str(out), "--quiet"]) == 0  # ...and a resume of a finished run just reports
    assert json.loads((out / "summary.json").read_text()) == summary
    # the adapt folder evaluates as its result, the Stage II policy, as the run's final evaluation did
    assert main(["eval", "--policy", str(out), "--task", "door-unlock", "--episodes", "2", "--reset", "fixed",
                 "--max-steps", "50", "--json", str(tmp_path / "eval.json"), "--quiet"]) == 0
    final, again = (json.loads(p.read_text()) for p in (out / "stage2/final_eval.json", tmp_path / "eval.json"))
    assert (again["successes"], again["lengths"], again["seed"]) == (final["successes"], final["lengths"], final["seed"])
    assert json.loads((out / "stage2/policy/config.json").read_text())["base"] == "../../stage1/policy"


def test_rl_online_env_steps_extends_a_finished_run(tmp_path, tiny_base, capsys):
    demos = tmp_path / "demos"
    assert main(["demos", "--task", "door-unlock", "--num", "1", "--reset", "fixed", "--out", str(demos), "--quiet"]) == 0
    out = tmp_path / "rl"
    stage2 = [a for s in TINY_ADAPT if s.startswith(("stage2.", "env.", "replay.")) for a in ("--set", s)]
    assert main(["rl", "--task", "door-unlock", "--demos", str(demos), "--base", str(tiny_base), "--reset", "fixed",
                 "--out", str(out), "--quiet", *stage2]) == 0
    capsys.readouterr()
    assert main(["rl", "--online-env-steps", "5", "--task", "door-unlock", "--demos", str(demos),
                 "--out", str(tmp_path / "new")]) == 2
    assert "expected --resume RUN_DIR" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()  # refused before its run.json was written
    assert main(["rl", "--resume", str(out), "--online-env-steps", "5", "--quiet"]) == 2
    assert "already has 5 online chunks" in capsys.readouterr().err
    assert main(["rl", "--resume", str(out), "--set", "stage2.tau=0.01", "--quiet"]) == 2
    assert "--set cannot change a resumed run" in capsys.readouterr().err
    assert main(["rl", "--resume", str(out), "--online-env-steps", "10", "--quiet"]) == 0
    state = json.loads((out / "state" / "state.json").read_text())
    assert state["counters"]["online_env_steps"] == 10 and state["counters"]["phase"] == "done"
    assert (out / "final_eval_5.json").exists() and (out / "final_eval.json").exists()
    assert "stage2.online_env_steps=10" in json.loads((out / "run.json").read_text())["set"]


def test_eval_defaults_to_the_protocol_seed_not_the_demo_seed():
    from midas.cli import build_parser
    from midas.evaluation import EVAL_SEED_OFFSET

    demo_seed = build_parser().parse_args(["demos", "--task", "door-lock", "--out", "x"]).seed
    eval_seed = build_parser().parse_args(["eval", "--task", "door-lock"]).seed
    assert eval_seed == demo_seed + EVAL_SEED_OFFSET


@pytest.mark.parametrize("command", ["rl", "adapt", "filtered-bc"])
def test_resume_of_a_missing_run_folder_is_one_sentence(tmp_path, capsys, command):
    assert main([command, "--resume", str(tmp_path / "nothing"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "No run to resume" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "nothing").exists()


def test_bad_override_is_one_sentence(tmp_path, capsys):
    assert main(["rl", "--task", "door-unlock", "--demos", str(tmp_path), "--out", str(tmp_path / "x"),
                 "--set", "stage2.no_such_field=1"]) == 2
    assert "no field 'no_such_field'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_pretrain_steps_move_the_end_of_the_cosine():
    from midas.cli import with_steps
    from midas.config import get_preset

    train = get_preset("cpu").pretrain.train
    assert train.decay_steps == train.steps - train.warmup_steps  # the preset's cosine ends at its last step
    shorter = with_steps(train, 6000, 128)
    assert (shorter.steps, shorter.batch_size, shorter.decay_steps) == (6000, 128, 6000 - train.warmup_steps)
    assert with_steps(train, None) == train
