"""``midas bench --backend ray`` and ``--grid``: the grid expansion and the backend's up-front checks (always), and,
where ray is installed, a real two-node Ray cluster on 127.0.0.1 (its results equal the local backend's) and a Ray
worker killed mid-run (its run resumes from its last checkpoint, nothing lost or duplicated)."""

import importlib.util
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from midas.bench import expand_grid, method_spec, split_methods
from midas.cli import main
from midas.errors import MidasError
from tests.test_cli import TINY_ADAPT

ROOT = Path(__file__).resolve().parents[1]
TASKS = "door-unlock,door-lock"  # two of the tasks whose instructions tiny_base caches
# long enough (30 online chunks, a checkpoint every 5) that a kill lands between checkpoints of the online phase
TINY_RUN = [*TINY_ADAPT, "stage2.online_env_steps=30", "stage2.checkpoint_every=5"]


# -- the grid ---------------------------------------------------------------------------------------------------------
def test_grid_expands_every_combination_of_the_rl_methods_and_keeps_evaluations_once():
    methods = expand_grid(["zero-shot", "midas", "dsrl"], ["stage2.parl_steps=10,30", "stage2.hidden=[8,8],[16,16]"])
    assert methods == ["zero-shot",
                       "midas@stage2.parl_steps=10,stage2.hidden=[8,8]", "midas@stage2.parl_steps=10,stage2.hidden=[16,16]",
                       "midas@stage2.parl_steps=30,stage2.hidden=[8,8]", "midas@stage2.parl_steps=30,stage2.hidden=[16,16]",
                       "dsrl@stage2.parl_steps=10,stage2.hidden=[8,8]", "dsrl@stage2.parl_steps=10,stage2.hidden=[16,16]",
                       "dsrl@stage2.parl_steps=30,stage2.hidden=[8,8]", "dsrl@stage2.parl_steps=30,stage2.hidden=[16,16]"]
    # a grid point is the method with the point's values after its own
    assert method_spec(methods[-1]).overrides == ("stage2.algorithm=dsrl", "stage2.parl_steps=30",
                                                  "stage2.hidden=[16,16]")
    assert method_spec("midas@stage2.parl_steps=10").kind == "rl"
    # the bench's command line lists them comma-separated; reading it back gives the same methods
    assert split_methods(",".join(methods)) == methods
    assert expand_grid(["bc", "midas"], []) == ["bc", "midas"]


@pytest.mark.parametrize("methods, grid, message", [
    (["midas"], ["stage2.parl_steps"], "is not SECTION.FIELD=V1,V2,..."),
    (["midas"], ["parl_steps=1,2"], "is not SECTION.FIELD=V1,V2,..."),
    (["midas"], ["stage1.train.steps=5,10"], "which every method of a (task, seed) shares"),
    (["midas"], ["stage2.parl_steps=1", "stage2.parl_steps=2"], "names stage2.parl_steps twice"),
    (["zero-shot", "bc"], ["stage2.parl_steps=1,2"], "expected one of them in --methods"),
    (["nope"], ["stage2.parl_steps=1,2"], "Unknown method 'nope'"),
])
def test_bad_grids_are_one_sentence(methods, grid, message):
    with pytest.raises(MidasError, match="^.*" + message.replace("(", r"\(").replace(")", r"\)")):
        expand_grid(methods, grid)


def test_grid_values_are_checked_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "results"
    argv = ["bench", "--out", str(out), "--runs", str(tmp_path / "runs"), "--methods", "bc,midas", "--grid",
            "stage2.parl_steps=2,x"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "stage2.parl_steps is 'x': expected an integer" in err
    assert main([*argv[:5], "--methods", "bc@stage2.parl_steps=2"]) == 2  # and a grid point of an evaluation
    assert "an evaluation of a shared policy" in capsys.readouterr().err
    assert not out.exists()


# -- choosing the backend ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("flags, message", [
    (["--address", "127.0.0.1:6379"], "--address is an option of --backend ray: expected --backend ray with it."),
    (["--gpus-per-run", "1"], "--gpus-per-run is an option of --backend ray"),
])
def test_ray_options_without_the_ray_backend_are_refused(tmp_path, capsys, flags, message):
    out = tmp_path / "results"
    assert main(["bench", "--out", str(out), "--runs", str(tmp_path / "runs"), *flags]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err
    assert not out.exists()


def test_the_ray_backend_without_ray_installed_is_one_sentence(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError, as where it is not installed
    out = tmp_path / "results"
    assert main(["bench", "--out", str(out), "--runs", str(tmp_path / "runs"), "--backend", "ray"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("midas bench: error: --backend ray needs the ray package: install midas with its ray extra"
                   " (pip install 'midas-rl[ray]').")
    assert not out.exists()


# -- a real cluster: two nodes on 127.0.0.1 ---------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture(scope="module")
def ray_cluster():
    """A head node and a worker node of one CPU each, started with `ray start` (a temp dir for Ray's files and the
    home folder, no auth token) and stopped at the end; yields the head's address and the environment."""
    if importlib.util.find_spec("ray") is None:
        pytest.skip("ray is not installed (the ray extra)")
    patch = pytest.MonkeyPatch()
    patch.setenv("RAY_AUTH_MODE", "disabled")  # before ray is imported, which reads it; the bench's driver is here
    import ray

    temp = Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))  # short: Ray's socket paths must stay under 108 bytes
    # the Ray workers import midas from this checkout, and Ray's files (a home folder too) go to the temp dir
    env = dict(os.environ, RAY_AUTH_MODE="disabled", HOME=str(temp / "home"), OMP_NUM_THREADS="1",
               RAY_USAGE_STATS_ENABLED="0", PYTHONPATH=str(ROOT))
    (temp / "home").mkdir()
    ray_cli, address = str(Path(sys.executable).parent / "ray"), f"127.0.0.1:{free_port()}"
    common = ["--num-cpus=1", "--node-ip-address=127.0.0.1", "--disable-usage-stats"]
    try:
        subprocess.run([ray_cli, "start", "--head", f"--port={address.split(':')[1]}", f"--temp-dir={temp}",
                        "--include-dashboard=false", *common], env=env, check=True, capture_output=True)
        subprocess.run([ray_cli, "start", f"--address={address}", *common], env=env, check=True, capture_output=True)
        ray.init(address=address, logging_level="ERROR")
        nodes = [node for node in ray.nodes() if node["Alive"]]
        ray.shutdown()
        assert len(nodes) == 2 and sum(node["Resources"]["CPU"] for node in nodes) == 2
        yield address, env
    finally:
        subprocess.run([ray_cli, "stop", "--force"], env=env, capture_output=True)
        patch.undo()
        shutil.rmtree(temp, ignore_errors=True)


def bench_argv(out, runs, base, methods, tasks=TASKS):
    return ["bench", "--tasks", tasks, "--methods", methods, "--seeds", "1", "--reset", "fixed", "--episodes", "2",
            "--base", str(base), "--out", str(out), "--runs", str(runs), "--quiet",
            *[a for s in TINY_RUN for a in ("--set", s)]]


def outcome(runs: Path) -> dict[str, dict]:
    """Every final evaluation under ``runs`` by its path, without what differs between two runs of it (timing,
    provenance, and the runs folder in the paths it names)."""
    found = {}
    for path in sorted([*runs.rglob("*.eval.json"), *runs.rglob("final_eval.json")]):
        data = json.loads(path.read_text().replace(str(runs), "RUNS"))
        found[str(path.relative_to(runs))] = {k: v for k, v in data.items() if k not in ("seconds", "provenance")}
    return found


def metrics_rows(run_dir: Path) -> list[dict]:
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines() if line]
    return [{k: v for k, v in row.items() if k != "wall_s"} for row in rows]


@pytest.fixture(scope="module")
def local_bench(tmp_path_factory, tiny_base):
    """The grid run on the local backend: the reference the Ray runs must equal."""
    work = tmp_path_factory.mktemp("local")
    assert main(bench_argv(work / "results", work / "runs", tiny_base, "zero-shot,bc,midas")) == 0
    return work


def test_a_two_node_ray_cluster_gives_the_local_backends_results(ray_cluster, local_bench, tiny_base, tmp_path):
    address, _ = ray_cluster
    out, runs = tmp_path / "results", tmp_path / "runs"
    assert main([*bench_argv(out, runs, tiny_base, "zero-shot,bc,midas"), "--backend", "ray", "--address",
                 address]) == 0
    reference = outcome(local_bench / "runs")
    assert len(reference) == 6 and outcome(runs) == reference  # 2 tasks x 3 methods, the same numbers
    for task in TASKS.split(","):
        assert metrics_rows(runs / task / "s0" / "midas") == metrics_rows(local_bench / "runs" / task / "s0" / "midas")
    ray_records = json.loads((out / "results.json").read_text())["runs"]
    local_records = json.loads((local_bench / "results" / "results.json").read_text())["runs"]
    assert [(r["task"], r["method"], r["success_rate"], r["mean_length"]) for r in ray_records] == \
        [(r["task"], r["method"], r["success_rate"], r["mean_length"]) for r in local_records]
    # every step ran as a Ray task, and the steps were spread over both nodes
    logs = [line for log in runs.rglob("*.log") for line in log.read_text().splitlines()]
    commands, notes = [line for line in logs if line.startswith("$ ")], [line for line in logs if line.startswith("# ")]
    assert len(commands) == len(notes) == 10  # per task: demos, Stage I, two evaluations and the rl run
    assert len({note.split(",")[0] for note in notes}) == 2
    # run again: everything is finished, nothing runs (no Ray task, no new log line)
    assert main([*bench_argv(out, runs, tiny_base, "zero-shot,bc,midas"), "--backend", "ray", "--address",
                 address]) == 0
    assert len([line for log in runs.rglob("*.log") for line in log.read_text().splitlines()]) == len(logs)


def test_a_ray_worker_killed_mid_run_is_retried_and_its_run_resumes(ray_cluster, local_bench, tiny_base, tmp_path):
    address, env = ray_cluster
    out, runs = tmp_path / "results", tmp_path / "runs"
    run_dir = runs / "door-unlock" / "s0" / "midas"
    argv = [*bench_argv(out, runs, tiny_base, "midas", tasks="door-unlock"), "--backend", "ray", "--address", address]
    bench = subprocess.Popen([sys.executable, "-m", "midas.cli", *argv], env=dict(env, PYTHONPATH=str(ROOT)),
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        # wait for the online phase past a checkpoint: the run's state is sealed and an online episode is logged
        while not ((run_dir / "state" / "state.json").exists() and (run_dir / "metrics.jsonl").exists()
                   and '"phase": "online"' in (run_dir / "metrics.jsonl").read_text()):
            assert bench.poll() is None, bench.communicate()[0]
            time.sleep(0.05)
        holder = json.loads((run_dir / ".midas.lock").read_text())["pid"]  # the midas rl process
        ray_worker = int(Path(f"/proc/{holder}/stat").read_text().rsplit(")", 1)[1].split()[1])  # its parent
        assert not (run_dir / "final_eval.json").exists()  # mid-run
        os.kill(ray_worker, signal.SIGKILL)
        output, _ = bench.communicate(timeout=1200)
    finally:
        if bench.poll() is None:
            bench.kill()
    assert bench.returncode == 0, output
    log = (runs / "door-unlock" / "s0" / "midas.log").read_text().splitlines()
    assert [line.split(" --")[0:2] for line in log if line.startswith("$ ")] == [
        ["$ midas rl", "task door-unlock"], ["$ midas rl", "resume " + str(run_dir)]]  # started once, resumed once
    workers = [line.rsplit("PID ", 1)[1] for line in log if line.startswith("# on Ray node")]
    assert len(workers) == 2 and workers[0] == str(ray_worker) != workers[1]
    # the killed rl process died with its Ray worker (it would hold the lock and the resume would be refused)
    stat = Path(f"/proc/{holder}/stat")
    assert not stat.exists() or stat.read_text().rsplit(")", 1)[1].split()[0] == "Z"  # gone, or dead and unreaped
    # nothing lost or duplicated: the same rows and final evaluation as the uninterrupted local run, one record
    reference = local_bench / "runs" / "door-unlock" / "s0" / "midas"
    assert metrics_rows(run_dir) == metrics_rows(reference)
    assert outcome(runs)["door-unlock/s0/midas/final_eval.json"] == \
        outcome(local_bench / "runs")["door-unlock/s0/midas/final_eval.json"]
    records = json.loads((out / "results.json").read_text())["runs"]
    assert [(r["task"], r["method"], r["seed"]) for r in records] == [("door-unlock", "midas", 0)]


def test_a_run_that_fails_on_a_ray_worker_is_reported_with_its_sentence(ray_cluster, local_bench, tiny_base, tmp_path,
                                                                        capsys):
    from midas.locks import run_lock

    address, _ = ray_cluster
    out, runs = tmp_path / "results", tmp_path / "runs"
    cell = runs / "door-unlock" / "s0"
    for made in ("demos", "stage1"):  # the shared demos and Stage I, as an earlier bench made them
        shutil.copytree(local_bench / "runs" / "door-unlock" / "s0" / made, cell / made)
    with run_lock(cell / "midas", "test"):  # another bench's midas rl on this cell: the child is refused
        assert main([*bench_argv(out, runs, tiny_base, "midas", tasks="door-unlock"), "--backend", "ray",
                     "--address", address]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "failed (exit 2: midas rl: error: Run folder " in err
    assert f"is in use by midas test (PID {os.getpid()}, started " in err
