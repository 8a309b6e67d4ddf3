"""Optional TensorBoard scalars beside metrics.jsonl (midas.runs): written when asked, cut back with the log; the
extra's absence is one sentence. Skipped where the tensorboard package (the extra) is not installed."""

import sys

import pytest

from midas.cli import main
from midas.runs import MetricsLog, RunLog


def scalars(folder):
    """{tag: [(step, value)]} of every event file in ``folder``."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(folder))
    events.Reload()
    return {tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]}


def test_runlog_mirrors_each_rows_numbers_and_a_cut_takes_them_back(tmp_path):
    pytest.importorskip("tensorboard")
    counters = {"env_steps": 0, "episode": 0}
    log = RunLog(tmp_path, lambda: dict(counters), tensorboard=True)
    log.log({"phase": "warmup", "warmup_step": 500, "critic_loss": 0.5})  # the warmup: its own counter is its x
    counters.update(env_steps=5, episode=1)
    log.log({"phase": "online", "success": True, "critic_loss": 0.25, "ci95": [0.1, 0.9], "note": "text"})
    counters.update(env_steps=10, episode=2)
    log.log({"phase": "eval", "success_rate": 0.5})
    found = scalars(tmp_path / "tensorboard")
    assert found == {"warmup/critic_loss": [(500, 0.5)], "online/success": [(5, 1.0)],
                     "online/critic_loss": [(5, 0.25)], "eval/success_rate": [(10, 0.5)]}  # counters, lists, text out
    log.cut(1)  # a resume from the checkpoint that had logged one row
    assert scalars(tmp_path / "tensorboard") == {"warmup/critic_loss": [(500, 0.5)]}
    assert len(log.metrics.rows()) == 1


def test_metrics_log_reopened_with_tensorboard_writes_the_rows_it_holds(tmp_path):
    pytest.importorskip("tensorboard")
    MetricsLog(tmp_path / "metrics.jsonl").append({"step": 100, "loss": 2.0, "seconds": 1.0})
    log = MetricsLog(tmp_path / "metrics.jsonl", tensorboard=True, x="step", skip=["seconds"])  # a resume, now on
    log.append({"step": 200, "loss": 1.0, "seconds": 2.0})
    assert scalars(tmp_path / "tensorboard") == {"train/loss": [(100, 2.0), (200, 1.0)]}


def test_tensorboard_without_the_extra_is_one_sentence(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # as if the tensorboard package were missing
    assert main(["rl", "--resume", str(tmp_path / "run"), "--tensorboard", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("midas rl: error: --tensorboard needs the tensorboard package") and len(err.splitlines()) == 1
    assert not (tmp_path / "run").exists()
