"""SIGINT and SIGTERM make the long commands checkpoint at a safe point and exit with one sentence (midas.stop); the
checkpoint resumes to the state of an uninterrupted run; checkpoints are sealed and a damaged one is refused."""

import contextlib
import dataclasses
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from midas import stop
from midas.algos.stage1 import train_stage1
from midas.cli import main
from midas.config import FlowTrainConfig, StageIConfig
from midas.errors import MidasError
from midas.policies import GeneralistPolicy
from tests.test_baselines import agent_config, assert_same_run, rows
from tests.test_cli import TINY_ADAPT
from tests.test_stage2 import make_run

ROOT = Path(__file__).resolve().parents[1]
SEED = 3


def stage2_sets(**values):
    """midas rl's --set arguments of the tiny CLI runs (tests.test_cli.TINY_ADAPT), ``stage2.KEY=VALUE`` replaced."""
    sets = dict(s.split("=", 1) for s in TINY_ADAPT if s.startswith(("stage2.", "env.", "replay.")))
    sets.update({f"stage2.{k}": str(v) for k, v in values.items()})
    return [a for key, value in sets.items() for a in ("--set", f"{key}={value}")]


def signal_on(owner, method: str, when, signum=signal.SIGTERM, times: int = 1, monkeypatch=None) -> list:
    """Make ``owner.method`` send this process ``signum`` (``times`` signals) on its first call for which
    ``when(call number)`` holds, as a user's kill would arrive in the middle of it; returns the calls made. A class's
    method is patched through ``monkeypatch`` (undone after the test)."""
    real, calls = getattr(owner, method), []

    def signalling(*args, **kwargs):
        calls.append(None)
        if when(len(calls)) and not getattr(signalling, "fired", False):
            signalling.fired = True
            for _ in range(times):
                os.kill(os.getpid(), signum)
        return real(*args, **kwargs)

    (monkeypatch.setattr if monkeypatch is not None else setattr)(owner, method, signalling)
    return calls


@pytest.fixture(scope="module")
def uninterrupted(tiny_base, door_unlock_demo, tmp_path_factory):
    run = make_run(tiny_base, door_unlock_demo, tmp_path_factory.mktemp("full") / "full",
                   agent_config("midas", checkpoint_every=10), seed=SEED)
    run.train()
    return run


# where each signal strikes: (the run or its agent, the method, when, what the checkpoint then holds)
SIGNALS = {
    "demo warmup": ("agent", "warmup_actor_update", lambda run, n: n == 2, lambda c: c["phase"] == "collect"
                    and c["env_steps"] == 0 and c["demo_warmup_step"] == 2),
    "collect": ("run", "run_episode", lambda run, n: n == 1, lambda c: c["phase"] == "collect" and c["env_steps"] == 5),
    "warmup": ("agent", "warmup_actor_update", lambda run, n: run.counters.phase == "warmup" and n >= 2,
               lambda c: c["phase"] == "warmup" and 0 < c["warmup_step"] < 4),
    "online updates": ("agent", "actor_update", lambda run, n: n == 7, lambda c: c["phase"] == "online"),
    "curve evaluation": ("run", "policy", lambda run, n: n == 2, lambda c: c["online_env_steps"] == 10),
    "final evaluation": ("run", "policy", lambda run, n: n == 4, lambda c: c["phase"] == "done"),
}


@pytest.mark.parametrize("where", sorted(SIGNALS))
def test_a_signal_checkpoints_at_the_next_safe_point_and_the_run_resumes_to_the_same_state(
        where, uninterrupted, tiny_base, door_unlock_demo, tmp_path):
    config = agent_config("midas", checkpoint_every=10)
    split = make_run(tiny_base, door_unlock_demo, tmp_path / "split", config, seed=SEED)
    owner, method, when, holds = SIGNALS[where]
    signal_on(split if owner == "run" else split.agent, method, lambda n: when(split, n))
    with stop.on_signals(), pytest.raises(stop.Interrupted) as error:
        split.train()
    assert error.value.checkpoint == tmp_path / "split/state" and error.value.exit_status == 143
    assert str(error.value) == f"interrupted by SIGTERM; checkpoint at {str(tmp_path / 'split/state')!r}."
    state = json.loads((tmp_path / "split/state/state.json").read_text())
    assert holds(state["counters"]), state["counters"]
    if where == "online updates":  # cut inside an episode's updates: the rest of them are owed
        assert 0 < state["pending"]["chunks_done"] < 5
    assert not (tmp_path / "split/final_eval.json").exists()
    resumed = make_run(tiny_base, door_unlock_demo, tmp_path / "split", config, seed=SEED)
    resumed.train()
    assert_same_run(resumed, uninterrupted)


def test_no_handler_no_stop(tiny_base, door_unlock_demo, tmp_path):
    """Outside midas.stop.on_signals a SIGTERM is what it always was (here: caught by the test)."""
    assert stop.requested() is None
    previous = signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt))
    try:
        with stop.on_signals():
            pass
        assert signal.getsignal(signal.SIGTERM) is not stop._handler  # put back
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_a_second_signal_aborts_at_once(tiny_base, door_unlock_demo, tmp_path):
    split = make_run(tiny_base, door_unlock_demo, tmp_path / "split", agent_config("midas"), seed=SEED)
    signal_on(split, "run_episode", lambda n: n == 1, times=2)
    with stop.on_signals(), pytest.raises(stop.Aborted, match="a second SIGTERM"):
        split.train()
    assert stop.requested() is None


def test_no_safe_point_within_the_grace_period_aborts(monkeypatch):
    monkeypatch.setattr(stop, "GRACE_S", 0.2)
    with stop.on_signals(), pytest.raises(stop.Aborted, match=r"no safe point within 0.2 s of the SIGINT"):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(5)  # a loop that never reaches a safe point


STAGE1 = StageIConfig(lora_rank=4, lora_alpha=4, train=FlowTrainConfig(
    steps=9, batch_size=4, warmup_steps=1, decay_steps=9, log_every=2, checkpoint_every=4))


def test_the_flow_trainer_checkpoints_on_a_signal_and_resumes_to_the_same_weights_and_log(
        tiny_base, door_unlock_demo, tmp_path, monkeypatch):
    full = train_stage1(tiny_base, [door_unlock_demo], STAGE1, tmp_path / "full", seed=SEED, quiet=True)
    signal_on(GeneralistPolicy, "loss", lambda n: n == 7, signum=signal.SIGINT, monkeypatch=monkeypatch)  # inside step 7: a window of 1 loss
    with stop.on_signals(), pytest.raises(stop.Interrupted) as error:
        train_stage1(tiny_base, [door_unlock_demo], STAGE1, tmp_path / "split", seed=SEED, quiet=True)
    assert error.value.checkpoint == tmp_path / "split/train/state" and error.value.exit_status == 130
    state = json.loads((tmp_path / "split/train/state/state.json").read_text())
    assert state["step"] == 7 and len(state["window"]) == 1
    monkeypatch.undo()
    resumed = train_stage1(tiny_base, [door_unlock_demo], STAGE1, tmp_path / "split", seed=SEED, quiet=True)
    for (name, a), b in zip(full.state_dict().items(), resumed.state_dict().values()):
        torch.testing.assert_close(b, a, rtol=0, atol=0, msg=name)
    assert rows(tmp_path / "split/train", drop=("seconds",)) == rows(tmp_path / "full/train", drop=("seconds",))


def test_midas_rl_interrupted_prints_one_sentence_and_resumes(door_unlock_demos, tiny_base, tmp_path, capsys,
                                                             monkeypatch):
    from midas.algos.online import Stage2Run

    out = tmp_path / "rl"
    signal_on(Stage2Run, "run_episode", lambda n: n == 2, monkeypatch=monkeypatch)  # the online episode
    argv = ["rl", "--task", "door-unlock", "--demos", str(door_unlock_demos), "--base", str(tiny_base), "--reset",
            "fixed", "--out", str(out), "--quiet", *stage2_sets()]
    assert main(argv) == 143
    err = capsys.readouterr().err
    assert err == (f"midas rl: interrupted by SIGTERM; checkpoint at {str(out / 'state')!r}; resume with"
                   f" 'midas rl --resume {out}'.\n")
    monkeypatch.undo()
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL and stop.requested() is None
    assert main(["rl", "--resume", str(out), "--quiet"]) == 0
    assert (out / "final_eval.json").exists()


def test_midas_bc_interrupted_resumes_by_the_same_command(door_unlock_demos, tiny_base, tmp_path, capsys, monkeypatch):
    out = tmp_path / "bc"
    argv = ["bc", "--task", "door-unlock", "--demos", str(door_unlock_demos), "--base", str(tiny_base),
            "--out", str(out), "--steps", "6", "--set", "stage1.train.checkpoint_every=100", "--quiet"]
    signal_on(GeneralistPolicy, "loss", lambda n: n == 3, signum=signal.SIGINT, monkeypatch=monkeypatch)
    assert main(argv) == 130
    err = capsys.readouterr().err
    assert err == (f"midas bc: interrupted by SIGINT; checkpoint at {str(out / 'train/state')!r}; resume with the same"
                   " midas bc command (same --out).\n")
    monkeypatch.undo()
    assert main(argv) == 0 and (out / "policy/adapter.safetensors").exists()
    assert json.loads((out / "train/metrics.jsonl").read_text().splitlines()[-1])["step"] == 6


def test_midas_adapt_interrupted_in_stage2_names_its_checkpoint(tiny_base, tmp_path, capsys, monkeypatch):
    from midas.algos.online import Stage2Run

    out = tmp_path / "adapt"
    signal_on(Stage2Run, "run_episode", lambda n: n == 1, monkeypatch=monkeypatch)  # Stage II's first collection
    assert main(["adapt", "--task", "door-unlock", "--demos", "1", "--reset", "fixed", "--base", str(tiny_base),
                 "--out", str(out), "--quiet", *[a for s in TINY_ADAPT for a in ("--set", s)]]) == 143
    assert capsys.readouterr().err == (f"midas adapt: interrupted by SIGTERM; checkpoint at"
                                       f" {str(out / 'stage2/state')!r}; resume with 'midas adapt --resume {out}'.\n")
    monkeypatch.undo()
    assert main(["adapt", "--resume", str(out), "--quiet"]) == 0 and (out / "summary.json").exists()


TINY_FILTERED_BC = ["filtered_bc.rounds=2", "filtered_bc.rollouts_per_round=2", "filtered_bc.steps_per_round=4",
                    "filtered_bc.batch_size=4", "filtered_bc.eval_every_rounds=1", "stage1.train.checkpoint_every=100",
                    "env.max_episode_steps=50", "stage2.curve_eval_episodes=2", "stage2.eval_episodes=2"]


def same_files(a: Path, b: Path, names) -> None:
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def filtered_bc_argv(demos, base, out):
    return ["filtered-bc", "--task", "door-unlock", "--demos", str(demos), "--base", str(base), "--reset", "fixed",
            "--seed", "1", "--out", str(out), "--quiet", *[a for s in TINY_FILTERED_BC for a in ("--set", s)]]


@pytest.fixture(scope="module")
def uninterrupted_filtered_bc_cli(door_unlock_demos, tiny_stage1, tmp_path_factory):
    full = tmp_path_factory.mktemp("fbc") / "full"
    assert main(filtered_bc_argv(door_unlock_demos, tiny_stage1, full)) == 0
    return full


@pytest.mark.parametrize("where", ["training", "rollouts"])
def test_midas_filtered_bc_interrupted_resumes_to_the_uninterrupted_result(where, uninterrupted_filtered_bc_cli,
                                                                          door_unlock_demos, tiny_stage1, tmp_path,
                                                                          capsys, monkeypatch):
    """SIGTERM in round 1's Stage I steps (a checkpoint there) or in its rollouts (nothing to save: the round is
    redone); --resume ends where an uninterrupted run ends."""
    from midas.algos import filtered_bc

    full, out = uninterrupted_filtered_bc_cli, tmp_path / "split"
    if where == "training":  # round 0 makes losses 1-4: the 6th is step 2 of round 1, saved when it ends
        signal_on(GeneralistPolicy, "loss", lambda n: n == 6, monkeypatch=monkeypatch)
        stopped_at = f"checkpoint at {str(out / 'round-1/state')!r}"
    else:  # evaluations: the initial curve one, round 0's rollouts and curve one, then round 1's rollouts
        signal_on(filtered_bc, "evaluate", lambda n: n == 4, monkeypatch=monkeypatch)
        stopped_at = "the files already written are intact"
    capsys.readouterr()
    assert main(filtered_bc_argv(door_unlock_demos, tiny_stage1, out)) == 143
    assert capsys.readouterr().err == (f"midas filtered-bc: interrupted by SIGTERM; {stopped_at}; resume with"
                                       f" 'midas filtered-bc --resume {out}'.\n")
    assert json.loads((out / "state.json").read_text())["round"] == 1 and not (out / "final_eval.json").exists()
    monkeypatch.undo()
    assert main(["filtered-bc", "--resume", str(out), "--quiet"]) == 0
    same_files(out, full, ["policy/adapter.safetensors"])
    state = lambda run: {k: v for k, v in json.loads((run / "state.json").read_text()).items()  # noqa: E731
                         if k != "wall_seconds"}
    assert state(out) == state(full) and rows(out) == rows(full)
    finals = [json.loads((run / "final_eval.json").read_text()) for run in (out, full)]
    assert (finals[0]["successes"], finals[0]["lengths"]) == (finals[1]["successes"], finals[1]["lengths"])


TINY_PRETRAIN = ["--tasks", "door-unlock", "--demos-per-task", "1", "--steps", "6", "--batch-size", "4",
                 "--eval-episodes", "1", "--quiet"]


@contextlib.contextmanager
def one_torch_thread():
    """With two torch threads, the instruction embeddings that a pretrained checkpoint ships differ in their last bits
    between a process that has already run the language model and one that has not (measured on this machine): float
    scheduling, not resume."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def uninterrupted_pretrain(tmp_path_factory):
    full = tmp_path_factory.mktemp("pretrain") / "full"
    with one_torch_thread():
        assert main(["pretrain", "--out", str(full), *TINY_PRETRAIN]) == 0
    return full


@pytest.mark.parametrize("where", ["training", "evaluation"])
def test_midas_pretrain_interrupted_resumes_by_the_same_command(where, uninterrupted_pretrain, tmp_path, capsys,
                                                               monkeypatch):
    """SIGTERM in the flow-matching steps (a checkpoint) or the per-task evaluation (nothing to save: it is made
    again); the same command again ends with the weights, loss log and evaluation of an uninterrupted run (all on
    one torch thread, as that run)."""
    with one_torch_thread():
        _pretrain_stop_and_resume(where, uninterrupted_pretrain, tmp_path, capsys, monkeypatch)


def _pretrain_stop_and_resume(where, full, tmp_path, capsys, monkeypatch) -> None:
    from midas.policies.generalist import pretrain

    out = tmp_path / "split"
    if where == "training":
        signal_on(GeneralistPolicy, "loss", lambda n: n == 3, monkeypatch=monkeypatch)
        stopped_at = f"checkpoint at {str(out / 'train/state')!r}"
    else:
        signal_on(pretrain, "evaluate", lambda n: n == 1, monkeypatch=monkeypatch)
        stopped_at = "the files already written are intact"
    capsys.readouterr()
    argv = ["pretrain", "--out", str(out), *TINY_PRETRAIN]
    assert main(argv) == 143
    assert capsys.readouterr().err == (f"midas pretrain: interrupted by SIGTERM; {stopped_at}; resume with the same"
                                       " midas pretrain command (same --out).\n")
    assert not (out / "eval/door-unlock.json").exists() and not (out / "report.json").exists()
    monkeypatch.undo()
    assert main(argv) == 0
    same_files(out, full, ["policy/model.safetensors", "policy/config.json"])
    assert rows(out / "train", drop=("seconds",)) == rows(full / "train", drop=("seconds",))
    evals = [json.loads((run / "eval/door-unlock.json").read_text()) for run in (out, full)]
    assert (evals[0]["successes"], evals[0]["lengths"]) == (evals[1]["successes"], evals[1]["lengths"])
    run = json.loads((out / "run.json").read_text())  # the first invocation's commit and machine, then the resume's
    assert run["provenance"]["command"] == shlex.join(["midas", *argv]) and "git_commit" in run["provenance"]
    assert len(run["resumed"]) == 1 and run["resumed"][0]["started"] >= run["provenance"]["started"]


def test_a_real_sigterm_stops_midas_rl_within_seconds(door_unlock_demos, tiny_base, tmp_path):
    out = tmp_path / "rl"
    sets = stage2_sets(online_env_steps=500)
    child = subprocess.Popen([sys.executable, "-m", "midas.cli", "rl", "--task", "door-unlock", "--demos",
                              str(door_unlock_demos), "--base", str(tiny_base), "--reset", "fixed", "--out", str(out),
                              "--quiet", *sets], stderr=subprocess.PIPE, text=True,
                             env=dict(os.environ, PYTHONPATH=str(ROOT)))
    deadline = time.monotonic() + 120
    while not any('"phase": "online"' in line for line in _lines(out / "metrics.jsonl")):
        assert child.poll() is None and time.monotonic() < deadline, child.stderr.read()
        time.sleep(0.05)
    sent = time.monotonic()
    child.send_signal(signal.SIGTERM)
    assert child.wait(timeout=60) == 143
    took = time.monotonic() - sent
    err = child.stderr.read()
    assert err.startswith("midas rl: interrupted by SIGTERM; checkpoint at") and len(err.splitlines()) == 1, err
    assert took < 30, took
    state = json.loads((out / "state/state.json").read_text())
    assert state["counters"]["phase"] == "online" and "checksum" in state


def _lines(path):
    return path.read_text().splitlines() if path.exists() else []


# -- sealed checkpoints -------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def finished_rl(door_unlock_demos, tiny_base, tmp_path_factory):
    """A finished midas rl run folder (10 online chunks): its sealed checkpoint is loaded by a resume or extension."""
    out = tmp_path_factory.mktemp("finished") / "rl"
    assert main(["rl", "--task", "door-unlock", "--demos", str(door_unlock_demos), "--base", str(tiny_base),
                 "--reset", "fixed", "--out", str(out), "--quiet", *stage2_sets(online_env_steps=10)]) == 0
    state = json.loads((out / "state/state.json").read_text())
    assert set(state["files"]) == {"agent.safetensors", "replay/main.safetensors", "replay/replay.json",
                                   "replay/success.safetensors"}
    return out


def damage(run, fault):
    agent = run / "state/agent.safetensors"
    if fault == "truncated agent":
        agent.write_bytes(agent.read_bytes()[:-100])
    elif fault == "swapped agent":  # a valid safetensors file, of another checkpoint: here the replay's
        shutil.copy(run / "state/replay/success.safetensors", agent)
    elif fault == "flipped byte in the agent's weights":
        data = bytearray(agent.read_bytes())
        data[-5] ^= 0x01
        agent.write_bytes(bytes(data))
    elif fault == "missing replay":
        (run / "state/replay/main.safetensors").unlink()
    elif fault == "edited state.json":
        path = run / "state/state.json"
        path.write_text(path.read_text().replace('"metrics_lines": ', '"metrics_lines": 1'))


@pytest.mark.parametrize("fault, message", [
    ("truncated agent", "agent.safetensors' does not match the SHA-256 its state.json records: expected the file"
                        " midas rl wrote with it (this one was cut short, damaged or swapped)."),
    ("swapped agent", "agent.safetensors' does not match the SHA-256 its state.json records"),
    ("flipped byte in the agent's weights", "agent.safetensors' does not match the SHA-256 its state.json records"),
    ("missing replay", "is incomplete (replay/main.safetensors missing): expected every file its state.json records."),
    ("edited state.json", "state.json' does not match its own checksum: expected the file midas rl wrote"),
])
def test_a_damaged_checkpoint_is_refused_in_one_sentence(fault, message, finished_rl, tmp_path, capsys):
    from tests.test_inputs import refused

    run = tmp_path / "rl"
    shutil.copytree(finished_rl, run)
    damage(run, fault)
    refused(["rl", "--resume", str(run), "--quiet"], capsys, tmp_path, message)


def unseal(state_folder):
    """Take the seal off a state folder's state.json, as midas wrote them before it sealed its checkpoints."""
    path = state_folder / "state.json"
    path.write_text(json.dumps({k: v for k, v in json.loads(path.read_text()).items() if k not in ("files", "checksum")}))


def test_a_checkpoint_without_a_seal_is_refused(finished_rl, tmp_path, capsys):
    """An unsealed state cannot be told from a damaged one (the fuzz test found damaged ones that loaded): refused."""
    from tests.test_inputs import refused

    run = tmp_path / "rl"
    shutil.copytree(finished_rl, run)
    unseal(run / "state")
    refused(["rl", "--resume", str(run), "--quiet"], capsys, tmp_path,
            f"Training state {str(run / 'state')!r} has no seal (no checksum in its state.json: written before midas"
            " sealed its checkpoints, or edited): expected a sealed checkpoint of midas rl; start the run again with a"
            " new --out.")


def test_a_flow_trainer_state_without_a_seal_is_refused(tiny_base, door_unlock_demo, tmp_path):
    short = dataclasses.replace(STAGE1, train=dataclasses.replace(STAGE1.train, steps=4))
    train_stage1(tiny_base, [door_unlock_demo], short, tmp_path / "bc", seed=SEED, quiet=True)
    unseal(tmp_path / "bc/train/state")
    with pytest.raises(MidasError, match=r"has no seal \(no checksum in its state.json: .*\): expected a sealed"
                                         r" checkpoint of midas's flow-matching trainer; start the run again"):
        train_stage1(tiny_base, [door_unlock_demo], STAGE1, tmp_path / "bc", seed=SEED, quiet=True)


def test_a_kill_between_the_two_renames_of_a_checkpoint_loses_nothing(finished_rl, tmp_path, capsys):
    """atomic_directory moves the old state aside, then the new one in: a kill between leaves no state/, only
    .state.old-*/state (and a finished .state.tmp-*); the next command puts the old one back."""
    run = tmp_path / "rl"
    shutil.copytree(finished_rl, run)
    (run / ".state.old-x").mkdir()
    (run / "state").rename(run / ".state.old-x/state")
    (run / ".state.tmp-y").mkdir()
    assert main(["rl", "--resume", str(run), "--online-env-steps", "15", "--quiet"]) == 0
    assert json.loads((run / "state/state.json").read_text())["counters"]["online_env_steps"] == 15
    assert sorted(p.name for p in run.iterdir() if p.name.startswith(".state")) == []


def test_a_damaged_flow_trainer_state_and_a_cut_log_line(tiny_base, door_unlock_demo, tmp_path):
    short = dataclasses.replace(STAGE1, train=dataclasses.replace(STAGE1.train, steps=4))
    train_stage1(tiny_base, [door_unlock_demo], short, tmp_path / "bc", seed=SEED, quiet=True)
    with (tmp_path / "bc/train/metrics.jsonl").open("a") as log:
        log.write('{"step": 6, "lo')  # a kill in the middle of a line
    tensors = tmp_path / "bc/train/state/tensors.safetensors"
    good = tensors.read_bytes()
    tensors.write_bytes(good[: len(good) // 2])
    with pytest.raises(MidasError, match=r"tensors.safetensors' does not match the SHA-256 its state.json records: "
                                         r"expected the file midas's flow-matching trainer wrote with it"):
        train_stage1(tiny_base, [door_unlock_demo], STAGE1, tmp_path / "bc", seed=SEED, quiet=True)
    tensors.write_bytes(good)
    train_stage1(tiny_base, [door_unlock_demo], STAGE1, tmp_path / "bc", seed=SEED, quiet=True)
    steps = [json.loads(line)["step"] for line in (tmp_path / "bc/train/metrics.jsonl").read_text().splitlines()]
    assert steps == [2, 4, 6, 8, 9]


@pytest.mark.parametrize("kind", ["generalist", "stage1", "stage2"])
def test_policy_weights_changed_since_they_were_written_are_refused(kind, tiny_base, tiny_stage1, finished_rl, tmp_path):
    from midas.policies.loading import load_policy

    source = {"generalist": tiny_base, "stage1": tiny_stage1 / "policy", "stage2": finished_rl / "policy"}[kind]
    folder = tmp_path / "policy" if kind != "stage2" else finished_rl / "policy-copy"  # the same depth: its base holds
    shutil.copytree(source, folder, dirs_exist_ok=True)
    load_policy(folder)
    weights = folder / {"generalist": "model.safetensors", "stage1": "adapter.safetensors",
                        "stage2": "actor.safetensors"}[kind]
    data = bytearray(weights.read_bytes())
    data[-3] ^= 0x10  # inside the last tensor's values: the file still parses
    weights.write_bytes(bytes(data))
    with pytest.raises(MidasError, match=r"does not match the SHA-256 its config.json records: expected the file"
                                         r" written with it \(this one was damaged or swapped since\)."):
        load_policy(folder)
