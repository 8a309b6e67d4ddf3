import json
import subprocess

from midas import provenance


def test_capture_records_the_commit_command_and_load_and_finish_closes_it():
    block = provenance.capture(["eval", "--task", "door-unlock", "--instruction", "open it"])
    assert block["command"] == "midas eval --task door-unlock --instruction 'open it'"
    commit = block["git_commit"]
    assert commit is None or (len(commit) == 40 and isinstance(block["git_dirty"], bool))
    assert block["started"] and block["finished"] is None and block["load_avg"]["end"] is None
    assert len(block["load_avg"]["start"]) == 3 and block["machine"]["cpu_count"] >= 1 and block["torch"]
    done = provenance.finish(block)
    assert done["finished"] and len(done["load_avg"]["end"]) == 3
    assert done["load_avg"]["start"] == block["load_avg"]["start"]
    assert block["finished"] is None  # the started block is left as it was, for the next writer
    json.dumps(done)  # it goes into JSON files


def test_no_git_no_repository_or_no_checkout_is_none_not_an_error(monkeypatch, tmp_path):
    unknown = {"git_commit": None, "git_dirty": None}
    package = tmp_path / "project" / "midas"
    package.mkdir(parents=True)
    (package.parent / "pyproject.toml").write_text("")
    monkeypatch.setattr(provenance, "SOURCE", package)
    assert provenance.git_state() == unknown  # a source folder outside any git repository (git fails)

    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")

    with monkeypatch.context() as patch:
        patch.setattr(subprocess, "run", no_git)
        assert provenance.git_state() == unknown
    monkeypatch.setattr(provenance, "SOURCE", tmp_path / "site-packages" / "midas")  # an installed wheel
    assert provenance.git_state() == unknown and provenance.capture([])["git_commit"] is None


def test_a_resume_is_listed_in_the_run_config(tmp_path):
    path = tmp_path / "config.json"
    path.write_text(json.dumps({"task": "door-unlock", "provenance": {"command": "midas rl"}}))
    provenance.record_resume(path, {"command": "midas rl --resume a"})
    provenance.record_resume(path, {"command": "midas rl --resume b"})
    saved = json.loads(path.read_text())
    assert saved["provenance"] == {"command": "midas rl"}
    assert [r["command"] for r in saved["resumed"]] == ["midas rl --resume a", "midas rl --resume b"]
    provenance.record_resume(tmp_path / "none.json", {})  # no run folder config: nothing to add to
    assert not (tmp_path / "none.json").exists()
