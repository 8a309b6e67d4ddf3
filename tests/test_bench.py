import json
import os
import shutil

import pytest

from midas.bench import paired_comparisons, paired_lines, run_conflicts, table_lines
from midas.cli import main
from midas.config import apply_overrides, get_preset
from midas.locks import LOCK_FILE, run_lock
from tests.test_cli import TINY_ADAPT


def bench_argv(out, runs, base, methods):
    return ["bench", "--tasks", "door-unlock", "--methods", methods, "--seeds", "1", "--reset", "fixed",
            "--episodes", "2", "--base", str(base), "--out", str(out), "--runs", str(runs), "--workers", "1",
            "--quiet"] + [a for s in TINY_ADAPT for a in ("--set", s)]


def test_bench_runs_the_grid_and_resumes_without_redoing_finished_runs(tmp_path, tiny_base, capsys):
    out, runs = tmp_path / "results", tmp_path / "runs"
    assert main(bench_argv(out, runs, tiny_base, "zero-shot,bc")) == 0
    bc_result = runs / "door-unlock" / "s0" / "bc.eval.json"
    first = bc_result.stat().st_mtime_ns
    # a larger grid over the same folders: the finished runs and the shared Stage I are reused, midas is added
    assert main(bench_argv(out, runs, tiny_base, "zero-shot,bc,midas")) == 0
    assert bc_result.stat().st_mtime_ns == first
    assert (runs / "door-unlock" / "s0" / "stage1.log").read_text().count("$ midas bc") == 1
    results = json.loads((out / "results.json").read_text())
    assert sorted(r["method"] for r in results["runs"]) == ["bc", "midas", "zero-shot"]
    midas_run = next(r for r in results["runs"] if r["method"] == "midas")
    assert midas_run["episodes"] == 2 and midas_run["curve"] and "midas rl" in midas_run["commands"][-1]
    assert (out / "curves" / "door-unlock.png").exists() and (out / "runs" / "door-unlock-midas-s0.json").exists()
    bc_run = next(r for r in results["runs"] if r["method"] == "bc")
    # bc finished in the first invocation: its record in the second still names the commands that made it
    assert [c.split()[1] for c in bc_run["commands"]] == ["demos", "bc", "eval"]
    assert midas_run["wall_minutes"] >= 0 and bc_run["wall_minutes"] >= 0  # the RL run and the evaluation timed themselves
    # provenance: what each run ran with, recorded by its midas command when it ran
    for run in results["runs"]:
        assert run["eval_seed"] == 1000 and run["provenance"]["finished"] and "load_avg" in run["provenance"]
    assert midas_run["provenance"]["command"].startswith("midas rl --task door-unlock")
    assert midas_run["provenance"]["run_started"]["started"] and midas_run["provenance"]["resumed"] == []
    assert midas_run["config"]["config"]["stage2"]["eval_episodes"] == 2 and midas_run["config"]["arguments"]["seed"] == 0
    assert "provenance" not in midas_run["config"]  # kept once, under provenance
    assert bc_run["config"]["policy"] == str(runs / "door-unlock" / "s0" / "stage1") and bc_run["config"]["seed"] == 1000
    assert midas_run["source"] == str(runs / "door-unlock" / "s0" / "midas")
    assert {(p["a"], p["b"]) for p in results["paired"]} == {("bc", "zero-shot"), ("midas", "zero-shot"), ("midas", "bc")}
    table = (out / "table.md").read_text()
    assert "| door-unlock |" in table and "| **average** |" in table and "Wall-clock per run" in table
    assert "## Paired comparisons" in table and "| midas − bc | 1 |" in table  # one pair: no interval
    assert f"| 3 | {runs} |" in table and "3 at " in table
    assert table.startswith("`midas bench --tasks door-unlock --methods zero-shot,bc,midas --seeds 0, ")
    # the bench locked its results folder and each (task, seed) folder, its midas children their run folders: all
    # released, and no lock file left behind
    assert not list(tmp_path.rglob(LOCK_FILE))


def test_a_run_folder_in_use_fails_the_bench_with_the_childs_sentence(tmp_path, tiny_base, tiny_stage1,
                                                                      door_unlock_demos, capsys):
    out, runs = tmp_path / "results", tmp_path / "runs"
    cell = runs / "door-unlock" / "s0"
    shutil.copytree(door_unlock_demos, cell / "demos")  # the shared demos and Stage I, as an earlier bench made them
    shutil.copytree(tiny_stage1, cell / "stage1")
    with run_lock(cell / "midas", "test"):  # another bench's midas rl on this cell
        assert main(bench_argv(out, runs, tiny_base, "midas,midas-no-exploration")) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "failed (exit 2: midas rl: error: Run folder " in err
    assert f"is in use by midas test (PID {os.getpid()}, started " in err
    # the failure did not stop the run after it: that one finished and is in the table written before the error
    assert [r["method"] for r in json.loads((out / "results.json").read_text())["runs"]] == ["midas-no-exploration"]


def test_bench_refuses_runs_made_with_other_settings_before_anything_runs(tmp_path, tiny_base, capsys):
    out, runs = tmp_path / "results", tmp_path / "runs"
    run_dir = runs / "door-unlock" / "s0" / "midas"
    run_dir.mkdir(parents=True)
    # a finished run of an earlier bench at another online budget: reusing it would put its numbers under this command
    made_with = [*TINY_ADAPT, "stage2.online_env_steps=3000", "stage2.eval_episodes=2"]
    (run_dir / "run.json").write_text(json.dumps({"run": "rl", "preset": "cpu", "reset": "fixed", "set": made_with}))
    (run_dir / "final_eval.json").write_text("{}")
    assert main(bench_argv(out, runs, tiny_base, "midas") + ["--set", "stage2.online_env_steps=7"]) == 2
    err = capsys.readouterr().err
    assert f"{run_dir} has stage2.online_env_steps=3000 (this bench: 7)" in err and "--online-env-steps N" in err
    assert not (out / "results.json").exists() and not (runs / "door-unlock" / "s0" / "stage1").exists()
    # the same settings in another order, or with a value spelled out that equals the preset's, are the same run
    assert run_conflicts(run_dir, "cpu", ["stage2.eval_episodes=2", *made_with, "stage2.tau=0.05"], "fixed") == []
    assert run_conflicts(run_dir, "cpu", made_with, "full") == [f"{run_dir} has --reset fixed (this bench: full)"]
    # Stage I is compared on the sections it depends on: a Stage II budget does not make it stale, its steps do
    assert run_conflicts(run_dir, "cpu", TINY_ADAPT, "fixed", sections=("env", "stage1")) == []
    assert "stage1.train.steps=5 (this bench: 6)" in run_conflicts(
        run_dir, "cpu", [*TINY_ADAPT, "stage1.train.steps=6"], "fixed", sections=("env", "stage1"))[0]


def test_bench_compares_the_config_a_run_saved_and_the_size_of_an_evaluation(tmp_path, tiny_base, capsys):
    out, cell = tmp_path / "results", tmp_path / "runs" / "door-unlock" / "s0"
    run_dir, made_with = cell / "midas", [*TINY_ADAPT, "stage2.eval_episodes=2"]
    run_dir.mkdir(parents=True)
    (run_dir / "run.json").write_text(json.dumps({"run": "rl", "preset": "cpu", "reset": "fixed", "set": made_with}))
    resolved = apply_overrides(get_preset("cpu"), made_with).to_dict()
    assert resolved["stage2"]["tau"] == 0.05
    # run.json alone would pass: the run was made when the preset's tau was another value; and it predates an option
    resolved["stage2"]["tau"] = 0.01
    del resolved["stage2"]["exploration_noise"]
    (run_dir / "config.json").write_text(json.dumps({"task": "door-unlock", "config": resolved}))
    assert run_conflicts(run_dir, "cpu", made_with, "fixed") == [f"{run_dir} has stage2.tau=0.01 (this bench: 0.05)"]
    (run_dir / "config.json").write_text(json.dumps({"task": "door-unlock"}))
    assert "cannot be compared" in run_conflicts(run_dir, "cpu", made_with, "fixed")[0]
    # a finished evaluation of another size is not this bench's, however its policy was made
    shutil.rmtree(run_dir)
    evaluation = cell / "bc.eval.json"
    evaluation.write_text(json.dumps({"task": "door-unlock", "episodes": 20, "seed": 1000, "success_rate": 0.5,
                                      "reset": {"kind": "fixed", "config": [0.0]}}))
    assert main(bench_argv(out, runs=cell.parent.parent, base=tiny_base, methods="bc")) == 2
    err = capsys.readouterr().err
    assert f"{evaluation} has episodes=20 (this bench: 2)" in err and len(err.strip().splitlines()) == 1
    assert not (cell / "stage1").exists() and not (out / "results.json").exists()
    evaluation.write_text(json.dumps({"task": "door-unlock", "episodes": 2, "seed": 1000, "reset": {"kind": "full"}}))
    assert main(bench_argv(out, runs=cell.parent.parent, base=tiny_base, methods="bc")) == 2
    assert 'has reset="full" (this bench: "fixed")' in capsys.readouterr().err


@pytest.mark.parametrize("args, message", [
    (["--methods", "midas,nope"], "Unknown method 'nope'"),
    (["--tasks", "door-unlok"], "Unknown task 'door-unlok'"),
    (["--seeds", "x"], "--seeds 'x'"),
    (["--set", "stage2.nope=1"], "no field 'nope'"),
])
def test_bench_bad_input_is_refused_before_anything_is_written(tmp_path, capsys, args, message):
    out = tmp_path / "results"
    assert main(["bench", "--out", str(out), "--runs", str(tmp_path / "runs"), *args]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_bench_unwritable_output(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["bench", "--out", str(blocker / "results")]) == 2
    assert "Cannot write to folder" in capsys.readouterr().err


def test_report_only_merges_the_records_of_other_benches(tmp_path, capsys):
    other = tmp_path / "other"
    (other / "runs").mkdir(parents=True)
    record = {"task": "door-unlock", "method": "zero-shot", "seed": 0, "success_rate": 0.6, "episodes": 50}
    (other / "runs" / "door-unlock-zero-shot-s0.json").write_text(json.dumps(record))
    argv = ["bench", "--tasks", "door-unlock", "--methods", "zero-shot,bc", "--seeds", "0,", "--out",
            str(tmp_path / "merged"), "--runs", str(tmp_path / "runs"), "--report-only", "--quiet"]
    assert main(argv) == 0
    assert "| door-unlock | - | - |" in (tmp_path / "merged" / "table.md").read_text()  # nothing finished here
    assert main([*argv, "--merge", str(other)]) == 0
    shown = os.path.relpath(other)  # an absolute --merge folder is written relative to the working directory
    table = (tmp_path / "merged" / "table.md").read_text()
    assert "| door-unlock | **60.0 ± 0.0** | - |" in table
    assert f"| 1 | {shown} |" in table and "1 without provenance" in table  # written before provenance was kept
    merged = json.loads((tmp_path / "merged" / "results.json").read_text())["runs"][0]
    assert merged["source"] == shown and merged["provenance"] is None
    assert main(argv) == 0  # now read back from this bench's own per-run JSON, which keeps where it came from
    assert f"| 1 | {shown} |" in (tmp_path / "merged" / "table.md").read_text()
    own = json.loads((tmp_path / "merged" / "runs" / "door-unlock-zero-shot-s0.json").read_text())
    assert own["source"] == shown
    (other / "runs" / "door-unlock-zero-shot-s0.json").write_text(json.dumps({"task": "door-unlock"}))
    (tmp_path / "merged" / "runs" / "door-unlock-zero-shot-s0.json").unlink()
    capsys.readouterr()
    assert main([*argv, "--merge", str(other)]) == 2
    assert "is not a per-run record" in capsys.readouterr().err
    assert "60.0" in (tmp_path / "merged" / "table.md").read_text()  # the table written before is intact
    assert main([*argv[:-2], "--merge", str(other)]) == 2  # --merge without --report-only
    assert main([*argv, "--merge", str(tmp_path / "nowhere")]) == 2


def test_table_is_mean_and_std_over_seeds_with_the_best_in_bold():
    records = [{"task": t, "method": m, "seed": s, "success_rate": v}
               for t, m, s, v in [("a", "bc", 0, 0.2), ("a", "bc", 1, 0.4), ("a", "midas", 0, 0.9), ("a", "midas", 1, 1.0),
                                  ("b", "bc", 0, 0.6), ("b", "bc", 1, 0.6), ("b", "midas", 0, 0.5), ("b", "midas", 1, 0.5)]]
    lines = table_lines(records, ["a", "b"], ["bc", "midas"])
    assert lines[2] == "| a | 30.0 ± 10.0 | **95.0 ± 5.0** |"
    assert lines[3] == "| b | **60.0 ± 0.0** | 50.0 ± 0.0 |"
    # average: per seed the mean over tasks (bc 40, 50; midas 70, 75), then mean +- std over seeds
    assert lines[4] == "| **average** | 45.0 ± 5.0 | **72.5 ± 2.5** |"
    assert "population standard deviation (np.std, ddof=0)" in lines[6] and "all 2 tasks" in lines[6]
    assert not any("Wall-clock" in line for line in lines)  # no run logged its time


def test_paired_comparisons_pair_the_shared_cells_later_column_minus_earlier():
    records = [{"task": t, "method": "bc", "seed": s, "success_rate": 0.5} for t in "ab" for s in range(3)]
    records += [{"task": t, "method": "midas", "seed": s, "success_rate": 0.8 + 0.02 * s} for t in "ab" for s in range(3)]
    records += [{"task": "a", "method": "dsrl", "seed": s, "success_rate": [0.4, 0.6][s]} for s in range(2)]
    paired = {(p["a"], p["b"]): p for p in paired_comparisons(records, ["bc", "midas", "dsrl"])}
    assert set(paired) == {("midas", "bc"), ("dsrl", "bc"), ("dsrl", "midas")}
    gain = paired[("midas", "bc")]
    assert gain["n"] == 6 and gain["mean_difference"] == pytest.approx(32.0) and gain["significant"]
    assert gain["p_value"] == pytest.approx(2 / 64) and gain["ci95"][0] > 0
    even = paired[("dsrl", "bc")]  # -10 and +10 on the two cells dsrl ran
    assert even["cells"] == [["a", 0], ["a", 1]] and even["mean_difference"] == 0.0 and not even["significant"]
    lines = paired_lines(list(paired.values()))
    assert "| midas − bc | 6 | +32.0 | [+30.7, +33.3] | 0.0312 | **significant** |" in lines
    assert paired_comparisons(records, ["bc", "midas"]) == paired_comparisons(list(reversed(records)), ["bc", "midas"])


def test_table_marks_cells_with_fewer_seeds():
    records = [{"task": "a", "method": "bc", "seed": s, "success_rate": 0.5} for s in range(3)]
    records += [{"task": "a", "method": "midas", "seed": 0, "success_rate": 0.8}]
    lines = table_lines(records, ["a"], ["bc", "midas"])
    assert lines[2] == "| a | 50.0 ± 0.0 | **80.0 ± 0.0 (n=1)** |"
    assert lines[3] == "| **average** | 50.0 ± 0.0 | **80.0 ± 0.0 (n=1)** |"
    assert any("k < 3 seeds" in line for line in lines)


def test_wall_clock_table_averages_the_timed_runs_only():
    records = [{"task": "a", "method": "midas", "seed": 0, "success_rate": 1.0, "wall_minutes": 20.0},
               {"task": "a", "method": "midas", "seed": 1, "success_rate": 1.0, "wall_minutes": 30.0},
               {"task": "a", "method": "midas", "seed": 2, "success_rate": 1.0},  # logged before wall_s existed
               {"task": "a", "method": "bc", "seed": 0, "success_rate": 0.5}]
    lines = table_lines(records, ["a", "b"], ["bc", "midas"])
    start = next(i for i, line in enumerate(lines) if line.startswith("Wall-clock"))
    assert lines[start + 2] == "| task | midas |"  # bc has no timed run: no column
    assert lines[start + 4:] == ["| a | 25.0 (n=2) |", "| b | - |"]


TINY_BASELINES = ["dice_rl.hidden=[16,16]", "dice_rl.bottleneck_dim=8", "dice_rl.num_critics=2",
                  "dice_rl.action_samples=2", "dice_rl.collect_env_steps=5", "dice_rl.warmup_steps=2",
                  "dice_rl.warmup_updates=1", "dice_rl.critic_updates_per_step=1", "dice_rl.actor_updates_per_step=1",
                  "dsrl.hidden=[16,16]", "dsrl.collect_env_steps=5", "dsrl.updates_per_step=1",
                  "filtered_bc.rounds=1", "filtered_bc.rollouts_per_round=2", "filtered_bc.steps_per_round=2",
                  "filtered_bc.batch_size=4"]


def test_bench_runs_the_baselines_side_by_side(tmp_path, tiny_base):
    out, runs = tmp_path / "results", tmp_path / "runs"
    argv = bench_argv(out, runs, tiny_base, "dice-rl,dsrl,filtered-bc") + [a for s in TINY_BASELINES
                                                                           for a in ("--set", s)]
    assert main(argv) == 0
    results = {r["method"]: r for r in json.loads((out / "results.json").read_text())["runs"]}
    assert sorted(results) == ["dice-rl", "dsrl", "filtered-bc"]
    assert all(r["episodes"] == 2 and r["curve"] and r["wall_minutes"] >= 0 for r in results.values())
    assert "midas filtered-bc" in results["filtered-bc"]["commands"][-1]
    assert "stage2.algorithm=dsrl" in results["dsrl"]["commands"][-1]
    saved = json.loads((runs / "door-unlock" / "s0" / "dice-rl" / "config.json").read_text())
    assert saved["config"]["stage2"]["algorithm"] == "dice-rl"
