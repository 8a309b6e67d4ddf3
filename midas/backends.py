"""How ``midas bench`` executes one step of its grid: on this machine, or as a task on a Ray cluster.

A :class:`Step` is one midas command of the grid (``midas.commands.Call``) with its log and the file that shows it
done. Where it runs, :func:`run_step` skips it if that file exists, continues it with its ``--resume`` call if its run
folder holds a ``run.json``, or else starts it, in a process of its own (``python -m midas.worker``). The bench loop
is the same for every backend; a backend only decides where ``run_step`` runs:

- :class:`LocalBackend`: in the bench's own threads, ``--workers`` at a time.
- :class:`RayBackend`: each step a Ray task declaring its CPUs (and GPUs), scheduled by the cluster at ``--address``
  (or a local one started for the command). A task whose worker dies (node lost, process killed) is retried by Ray;
  since the choice between starting and resuming is made where the step runs, the retry resumes the run from its last
  checkpoint. Run folders must therefore lie on a path every node reaches under the same name (shared storage).
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from midas.commands import Call
from midas.errors import MidasError, reason

PARENT_PID_ENV = "MIDAS_PARENT_PID"  # set for the worker process: it dies with this process (midas.worker)
RAY_MAX_RETRIES = 3  # Ray's default: retries of a task whose worker or node died (not of a run that failed)


@dataclass(frozen=True)
class Step:
    """One midas command of the grid: ``call`` writes ``done`` when it has finished; ``resume``, if given, continues
    it once its run folder (``resume``'s ``--resume``) holds a ``run.json``. Paths are relative to ``cwd``."""

    call: Call
    log: str
    done: str
    cwd: str
    resume: Call | None = None

    def path(self, name: str) -> Path:
        return Path(self.cwd, name)


def run_step(step: Step, where: str | None = None) -> None:
    """Skip ``step`` if done, else resume or start it (decided here, where it runs, so a retry resumes); ``where``
    says in the log which machine ran it."""
    if step.path(step.done).exists():
        return
    started = step.resume is not None and step.path(step.resume.options["resume"]).joinpath("run.json").exists()
    run_midas(step.resume if started else step.call, step.path(step.log), step.cwd, where)


def run_midas(call: Call, log: Path, cwd: str | None = None, where: str | None = None) -> None:
    """Run ``call`` in a worker process, single-threaded (two runs share the 2 cores), appending its output to
    ``log`` after the equivalent command line; raise on failure.

    A process per run, not a thread: torch's thread count is fixed when it is first imported, and a run can crash,
    be killed or leak memory without taking the bench down.
    """
    log.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", **{PARENT_PID_ENV: str(os.getpid())})
    with log.open("a") as handle:
        handle.write(f"# {where}\n" if where else "")
        handle.write("$ " + call.command_line() + "\n")
        handle.flush()
        done = subprocess.run([sys.executable, "-m", "midas.worker", call.to_json()], stdout=handle,
                              stderr=subprocess.STDOUT, env=env, cwd=cwd)
    if done.returncode != 0:
        lines = [line for line in log.read_text().splitlines() if line.strip()]
        why = f": {lines[-1]}" if lines and lines[-1].startswith("midas ") else ""  # a MidasError's one line
        raise MidasError(f"'{call.command_line()}' failed (exit {done.returncode}{why}); see {log}.")


class LocalBackend:
    """Steps in worker processes on this machine, ``workers`` at a time."""

    name = "local"

    def __init__(self, workers: int):
        self.workers = workers

    def slots(self, jobs: int) -> int:
        """How many runs the bench keeps in flight."""
        return self.workers

    def start(self) -> None:
        pass

    def execute(self, step: Step) -> None:
        run_step(step)

    def close(self) -> None:
        pass


def _ray_task(step: Step) -> None:
    """What a Ray worker runs (wrapped by ``ray.remote`` when a RayBackend starts, so ray stays optional)."""
    import ray

    run_step(step, where=f"on Ray node {ray.get_runtime_context().get_node_id()}, worker PID {os.getpid()}")


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise MidasError("--backend ray needs the ray package: install midas with its ray extra"
                         " (pip install 'midas-rl[ray]').") from None
    return ray


class RayBackend:
    """Each step a Ray task with ``cpus`` CPUs and ``gpus`` GPUs declared, on the cluster at ``address`` (None: a
    local cluster started for the bench and stopped after it); Ray retries a task whose worker or node dies."""

    name = "ray"

    def __init__(self, address: str | None, cpus: float = 1.0, gpus: float = 0.0, quiet: bool = False):
        if address is None:  # a cluster of this command alone: no token file (Ray reads this when imported)
            os.environ.setdefault("RAY_AUTH_MODE", "disabled")
        self.ray = import_ray()  # now, so that a missing ray is refused before anything is written
        self.address, self.cpus, self.gpus, self.quiet = address, cpus, gpus, quiet
        self.task: Any = None

    def start(self) -> None:
        ray = self.ray
        own = {"include_dashboard": False} if self.address is None else {}  # a cluster of its own needs no dashboard
        try:
            ray.init(address=self.address, log_to_driver=False, logging_level="ERROR" if self.quiet else "WARNING",
                     **own)
        except Exception as error:  # ConnectionError, and Ray's own errors: an address that holds no cluster
            if self.address is None:
                raise MidasError(f"Cannot start a local Ray cluster ({reason(error)}): expected ray to run on this"
                                 " machine, or --address of a running cluster.") from None
            raise MidasError(f"Cannot reach a Ray cluster at --address {self.address} ({reason(error)}): expected"
                             " the address that `ray start --head` printed (HOST:PORT) or 'auto'.") from None
        self.task = ray.remote(_ray_task).options(num_cpus=self.cpus, num_gpus=self.gpus,
                                                  max_retries=RAY_MAX_RETRIES)

    def slots(self, jobs: int) -> int:
        # every run in flight at once: Ray queues the tasks and starts each where its resources are free
        return max(jobs, 1)

    def execute(self, step: Step) -> None:
        try:
            self.ray.get(self.task.remote(step))
        except self.ray.exceptions.RayTaskError as error:  # run_step raised: the run failed, with its sentence
            cause = error.cause
            raise (cause if isinstance(cause, MidasError) else MidasError(
                f"'{step.call.command_line()}' failed on a Ray worker ({reason(cause)}); see {step.log}.")) from None
        except self.ray.exceptions.RayError as error:  # the worker or node died more often than Ray retries
            raise MidasError(f"'{step.call.command_line()}' was lost with its Ray worker {RAY_MAX_RETRIES + 1} times"
                             f" ({reason(error)}); run the bench again to resume it.") from None

    def close(self) -> None:
        if self.task is not None:
            self.ray.shutdown()  # disconnects; stops the cluster if start() made it
            self.task = None


def make_backend(name: str, workers: int, address: str | None = None, cpus: float | None = None,
                 gpus: float | None = None, quiet: bool = False) -> LocalBackend | RayBackend:
    """The backend ``midas bench --backend NAME`` runs its steps on."""
    if name == "local":
        given = [flag for flag, value in (("--address", address), ("--cpus-per-run", cpus), ("--gpus-per-run", gpus))
                 if value is not None]
        if given:
            raise MidasError(f"{given[0]} is an option of --backend ray: expected --backend ray with it.")
        return LocalBackend(workers)
    if (cpus is not None and cpus <= 0) or (gpus is not None and gpus < 0):
        raise MidasError("--cpus-per-run must be positive and --gpus-per-run at least 0.")
    return RayBackend(address, 1.0 if cpus is None else cpus, 0.0 if gpus is None else gpus, quiet=quiet)
