"""The unseen-object study (benchmarks/unseen_study.py) end to end at a tiny size, and its statistics."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "unseen_study.py"


def _study():
    sys.path.insert(0, str(SCRIPT.parent))  # its `common` helpers
    spec = importlib.util.spec_from_file_location("unseen_study", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclass needs its module registered
    spec.loader.exec_module(mod)
    return mod


def test_hierarchical_bootstrap_brackets_the_truth():
    study = _study()
    rng = np.random.default_rng(0)
    a = [rng.random(200) < 0.6 for _ in range(3)]
    b = [rng.random(200) < 0.3 for _ in range(3)]
    m, lo, hi = study.hierarchical_bootstrap([x.astype(float) for x in a])
    assert lo < m < hi and lo < 0.6 < hi and hi - lo < 0.2
    d, lo, hi = study.hierarchical_bootstrap([x.astype(float) for x in a], [x.astype(float) for x in b])
    assert lo < d < hi and lo > 0  # a clear difference excludes zero
    d, lo, hi = study.hierarchical_bootstrap([x.astype(float) for x in a], [x.astype(float) for x in a])
    assert d == 0 and lo < 0 < hi


def test_task_entries_are_names_or_joins():
    study = _study()
    assert study.task_entry("chair+bucket") == ["chair", "bucket"] and study.task_entry("door") == ["door"]
    for bad in ("sofa", "chair+chair", "drawer+"):
        with pytest.raises(Exception, match="joined by"):
            study.task_entry(bad)


def test_evaluation_never_runs_past_the_tasks_own_step_limit(tmp_path):
    study = _study()
    run = tmp_path / "run"
    (run / "model").mkdir(parents=True)

    def longest(task, steps):
        (run / "model" / "model.json").write_text(json.dumps({"demo_length": {task: {"max": steps, "mean": steps}}}))

    longest("BagbcPushChair-v1", 193)  # bagbc eval's default would be 240 steps, the task's limit is 200
    assert study.step_limit(run, "BagbcPushChair-v1", None) == 200
    longest("BagbcOpenDrawer-v1", 250)  # 300 of the drawer's 400: bagbc eval's default ('auto') stands
    assert study.step_limit(run, "BagbcOpenDrawer-v1", None) is None
    assert study.step_limit(run, "BagbcPushChair-v1", 50) == 50  # --max-steps wins
    assert study.step_limit(tmp_path / "untrained", "BagbcPushChair-v1", None) is None


def test_study_runs_end_to_end_and_reuses_finished_stages(tmp_path):
    """A multi-task entry (the single-task one is the same path with one task), at a tiny size."""
    study = _study()
    args = ["--tasks", "drawer+door", "--out", str(tmp_path), "--seeds", "0", "--episodes", "1", "--demos", "1",
            "--points", "64", "--steps", "3", "--batch-size", "4", "--members", "2", "--max-steps", "4", "--tiny",
            "--held-out", "1"]
    # the recipe search's half first: single learners on training and validation objects, nothing on test
    searched = study.main(args + ["--search"])
    first = [json.loads(line)["stage"] for line in (tmp_path / "timings.jsonl").read_text().splitlines()]
    learnt = [s for s in first if s.startswith(("train ", "eval ", "offline "))]
    assert learnt and not [s for s in learnt if s.endswith(" test") or "ensemble" in s]
    assert "eval drawer+door single-s0 door val" in learnt
    for label in (f"{t} (learnt with drawer+door)" for t in ("BagbcOpenDrawer-v1", "BagbcOpenDoor-v1")):
        assert set(searched["tasks"][label]) == {"single", "seeds_finished"}
        assert set(searched["tasks"][label]["single"]) == {"train", "val", "offline_val"}
    header = (tmp_path / "search-table.md").read_text().splitlines()[0]
    assert "success, val" in header and "test" not in header and not (tmp_path / "table.md").exists()
    out = study.main(args)  # the full study reuses the search's runs and evaluations
    labels = [f"{t} (learnt with drawer+door)" for t in ("BagbcOpenDrawer-v1", "BagbcOpenDoor-v1")]
    assert sorted(out["tasks"]) == sorted(labels)
    for label in labels:
        res = out["tasks"][label]
        for kind in ("single", "ensemble2"):
            for split in ("train", "val", "test"):
                assert len(res[kind][split]["per_seed"]) == 1 and 0 <= res[kind][split]["mean"] <= 1
            assert res[kind]["offline_val"]["mean"] > 0 and res[kind]["offline_test"]["mean"] > 0
        assert set(res["difference"]) == {"train", "val", "test"}
    table = (tmp_path / "table.md").read_text()
    assert f"| {labels[0]} | single |" in table and f"| {labels[1]} | ensemble2 |" in table
    assert "ensemble − single" in table and "held-out demonstrations of" in table
    stages = [json.loads(line)["stage"] for line in (tmp_path / "timings.jsonl").read_text().splitlines()]
    assert stages[0] == "collect BagbcOpenDrawer-v1" and "collect BagbcOpenDoor-v1" in stages
    # one learner pair on both tasks' demonstrations, each evaluated on each task's three splits
    assert [s for s in stages if s.startswith("train ")] == ["train drawer+door single-s0",
                                                            "train drawer+door ensemble2-s0"]
    assert sum(s.startswith("eval ") for s in stages) == 12 and "eval drawer+door single-s0 door val" in stages
    # the offline action error on held-out validation and test demonstrations, per learner and task
    assert sum(s.startswith("offline ") for s in stages) == 8
    # the failure probe replays the recorded episodes through Policy and gets each one's outcome
    sys.path.insert(0, str(SCRIPT.parent))
    import cabinet_stalls

    probe = cabinet_stalls.main(["--study", str(tmp_path), "--task", "door", "--learnt-with", "drawer+door",
                                 "--runs", "single-s0", "--episodes", "1"])
    assert sum(r["episodes"] for r in probe.values()) == 3  # one a split, each as results.json recorded it
    assert all(set(r["modes"]) <= {"ok", "partial", "far", "noclose", "nopull"} for r in probe.values())
    study.main(args)  # every stage is finished: nothing runs again
    assert len((tmp_path / "timings.jsonl").read_text().splitlines()) == len(stages)
    # --distill: the ensemble's student, evaluated alike, into its own files (the comparison's table stays)
    distilled = study.main(args + ["--distill"])
    added = [json.loads(line)["stage"] for line in (tmp_path / "timings.jsonl").read_text().splitlines()][len(stages):]
    assert [s for s in added if s.startswith("train ")] == ["train drawer+door student-s0"]
    assert sum(s.startswith("eval ") for s in added) == 6 and sum(s.startswith("offline ") for s in added) == 4
    student = json.loads((tmp_path / "runs" / "drawer+door" / "student-s0" / "run.json").read_text())["config"]
    assert Path(student["teacher"]).parent.name == "ensemble2-s0" and student["members"] == 1
    for label in labels:
        res = distilled["tasks"][label]
        assert set(res["student - ensemble2"]) == set(res["student - single"]) == {"train", "val", "test"}
        assert res["single"] == out["tasks"][label]["single"]  # the same runs, the same evaluations
    assert "student − ensemble2" in (tmp_path / "distill-table.md").read_text()
    assert "student" not in (tmp_path / "table.md").read_text()
    again = (tmp_path / "timings.jsonl").read_text().splitlines()
    with pytest.raises(Exception, match="--distill needs the ensembles"):
        study.main(args + ["--distill", "--search"])
    # --table-only with a seed that never trained: nothing runs, the table holds the finished seed
    part = study.main(args[:args.index("--seeds") + 2] + ["1"] + args[args.index("--seeds") + 2:] + ["--table-only"])
    assert part["tasks"][labels[0]]["seeds_finished"] == [0]
    assert (tmp_path / "timings.jsonl").read_text().splitlines() == again
    # another recipe's conversion in the same OUT: refused, not trained on
    from bagbc.errors import UserError

    with pytest.raises(UserError, match="converted with frame world, the recipe asks frame centred: give another --out"):
        study.main(args + ["--frame", "centred"])
    # a record without its data (a fresh clone's shipped runs): --table-only reads the runs' results
    import shutil

    for folder in ("data", "data-val", "data-test", "demos", "demos-val", "demos-test"):
        shutil.rmtree(tmp_path / folder)
    record = study.main(args + ["--table-only"])
    for label in labels:
        assert record["tasks"][label] == out["tasks"][label]
    assert study.main(args + ["--table-only", "--distill"])["tasks"][labels[0]] == distilled["tasks"][labels[0]]
    assert (tmp_path / "timings.jsonl").read_text().splitlines() == again


def test_failure_modes_on_constructed_rollouts():
    sys.path.insert(0, str(SCRIPT.parent))
    from cabinet_failures import failure_mode

    assert failure_mode(True, 0.5, False, 0.0) == "ok"
    assert failure_mode(False, 0.2, False, 0.8) == "partial"  # pushed open without reaching the handle
    assert failure_mode(False, 0.04, True, 0.1) == "far"
    assert failure_mode(False, 0.01, False, 0.1) == "noclose"
    assert failure_mode(False, 0.01, True, 0.1) == "nopull"


def test_gauge_hands_the_chosen_part_of_the_action_to_the_expert():
    sys.path.insert(0, str(SCRIPT.parent))
    import numpy as np
    import torch
    from cabinet_failures import NEAR
    from cabinet_state_gauge import mixed

    class Scene:  # the tool 10 cm from the handle, then within NEAR of it, then away again
        def __init__(self):
            self.gaps = iter([0.1, NEAR / 2, 0.1])  # one read a step

        def read(self):
            return {"tcp_p": np.zeros(3), "handle": np.array([next(self.gaps), 0.0, 0.0])}

    learner = lambda obs: torch.zeros(1, 7)  # noqa: E731
    expert = lambda s: np.arange(1, 8, dtype=np.float32)  # noqa: E731
    assert mixed(learner, expert, Scene(), "none")(None).eq(0).all()
    got = mixed(learner, expert, Scene(), "translation")(None)[0]
    assert got[:3].tolist() == [1, 2, 3] and got[3:].eq(0).all()
    assert mixed(learner, expert, Scene(), "gripper")(None)[0].tolist() == [0] * 6 + [7]
    for part, before, after in (("approach", 1, 0), ("grasp", 0, 1)):  # the phase switch latches
        act = mixed(learner, expert, Scene(), part)
        steps = [bool(act(None)[0, 0]) for _ in range(3)]
        assert steps == [bool(before), bool(after), bool(after)], part


def test_chair_gauge_hands_the_chosen_part_to_the_expert_and_knows_a_hold():
    sys.path.insert(0, str(SCRIPT.parent))
    import numpy as np
    from chair_state_gauge import held, mixed_action

    learner, expert = np.zeros(20, np.float32), lambda: np.arange(1, 21, dtype=np.float32)
    assert not mixed_action(learner, expert, "none", True).any()
    assert np.flatnonzero(mixed_action(learner, expert, "gripper", False)).tolist() == [7]  # the left gripper
    assert np.flatnonzero(mixed_action(learner, expert, "arm", False)).tolist() == list(range(7))
    assert np.flatnonzero(mixed_action(learner, expert, "base", False)).tolist() == [17, 18, 19]
    assert mixed_action(learner, expert, "approach", False).all() and not mixed_action(learner, expert, "approach",
                                                                                        True).any()
    assert not mixed_action(learner, expert, "carry", False).any() and mixed_action(learner, expert, "carry",
                                                                                     True).all()
    assert not learner.any()  # the learner's own action is left as it was
    grip = np.array([1.0, 2.0, 0.9])
    at = grip - np.array([0.0, 0.0, 0.03])  # the tool where the expert grips: 3 cm below the edge

    def state(tool, finger):
        return {"grip": grip, "tcp_p": tool, "finger": finger}

    assert held(state(at, 0.03))  # closed on the back
    assert not held(state(at, 0.002))  # closed on nothing
    assert not held(state(at, 0.04))  # open
    assert not held(state(at + np.array([0.05, 0.0, 0.0]), 0.03))  # closed 5 cm away


def test_a_dataset_converted_otherwise_than_the_recipe_is_refused(tmp_path):
    study = _study()
    from bagbc.errors import UserError
    from bagbc.sim.observe import ObsConfig

    (tmp_path / "manifest.json").write_text(json.dumps({"obs": ObsConfig(points=64, per_group=50).record()}))
    study.same_recipe(tmp_path, study.Recipe(points=64))  # the recipe's own conversion is reused
    with pytest.raises(UserError, match="converted with per-group 50, the recipe asks per-group 200"):
        study.same_recipe(tmp_path, study.Recipe(points=64, per_group=200))
    with pytest.raises(UserError, match="frame world, tool tcp_pose, the recipe asks frame centred, tool left_tcp_pose"):
        study.same_recipe(tmp_path, study.Recipe(points=64, frame="centred", tool="left_tcp_pose"))
