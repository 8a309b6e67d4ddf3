"""The run log shared by Stage II, Filtered BC and flow training (``midas.runs``)."""

import json

from midas.runs import MetricsLog, RunLog


def test_rows_start_with_the_counters_and_a_resume_cuts_back_to_the_commit(tmp_path, monkeypatch):
    import midas.runs

    now = [0.0]
    monkeypatch.setattr(midas.runs, "time", type("Clock", (), {"monotonic": staticmethod(lambda: now[0])}))
    counters = {"episode": 0}
    log = RunLog(tmp_path, lambda: dict(counters))
    log.cut(0)
    now[0] = 2.0
    log.log({"phase": "collect"})
    now[0] = 3.0
    committed = log.commit()  # the checkpoint, 3 s in
    assert committed == {"wall_seconds": 3.0, "metrics_lines": 1}
    counters["episode"], now[0] = 1, 5.0
    log.log({"phase": "online"})  # logged after the checkpoint, then lost to an interruption
    now[0] = 10.0
    resumed = RunLog(tmp_path, lambda: dict(counters))
    resumed.cut(committed["metrics_lines"])
    resumed.start_clock(committed["wall_seconds"])
    now[0] = 11.5
    resumed.log({"phase": "online"})  # 3 s before the interruption's checkpoint, 1.5 s since
    rows = MetricsLog(tmp_path / "metrics.jsonl").rows()
    assert rows == [{"episode": 0, "wall_s": 2.0, "phase": "collect"}, {"episode": 1, "wall_s": 4.5, "phase": "online"}]
    assert (tmp_path / "metrics.jsonl").read_text().splitlines()[0] == json.dumps(rows[0])


def test_keep_filters_rows_and_a_missing_log_has_none(tmp_path):
    log = MetricsLog(tmp_path / "metrics.jsonl")
    assert log.rows() == [] and log.count() == 0
    log.keep(lambda row: True)  # nothing to filter: no file made
    assert not log.path.exists()
    for step in (1, 2, 3):
        log.append({"step": step})
    log.keep(lambda row: row["step"] <= 2)
    assert log.rows() == [{"step": 1}, {"step": 2}] and log.count() == 2
