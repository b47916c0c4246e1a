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


def test_study_runs_end_to_end_and_reuses_finished_stages(tmp_path):
    """A single-task entry and a multi-task one sharing its demonstrations, at a tiny size."""
    study = _study()
    args = ["--tasks", "drawer", "drawer+door", "--out", str(tmp_path), "--seeds", "0", "--episodes", "1",
            "--demos", "1", "--points", "64", "--steps", "3", "--batch-size", "4", "--members", "2", "--max-steps", "4",
            "--tiny", "--held-out", "1"]
    out = study.main(args)
    res = out["tasks"]["BagbcOpenDrawer-v1"]
    for kind in ("single", "ensemble2"):
        for split in ("train", "val", "test"):
            assert len(res[kind][split]["per_seed"]) == 1 and 0 <= res[kind][split]["mean"] <= 1
    assert set(res["difference"]) == {"train", "val", "test"}
    joined = [f"{t} (learnt with drawer+door)" for t in ("BagbcOpenDrawer-v1", "BagbcOpenDoor-v1")]
    assert all(set(out["tasks"][j]["difference"]) == {"train", "val", "test"} for j in joined)
    table = (tmp_path / "table.md").read_text()
    assert "| BagbcOpenDrawer-v1 | single |" in table and "ensemble − single" in table
    assert f"| {joined[1]} | ensemble2 |" in table
    stages = [json.loads(line)["stage"] for line in (tmp_path / "timings.jsonl").read_text().splitlines()]
    assert stages[0] == "collect BagbcOpenDrawer-v1" and stages.count("collect BagbcOpenDrawer-v1") == 1
    assert "train drawer+door ensemble2-s0" in stages
    # 2 learners x 3 splits for drawer, then for each of the joined learners' 2 tasks
    assert sum(s.startswith("eval ") for s in stages) == 6 + 12
    # the offline action error on held-out validation and test demonstrations, for every learner and task
    assert sum(s.startswith("offline ") for s in stages) == 4 + 8
    assert res["single"]["offline_val"]["mean"] > 0 and "held-out demonstrations of" in table
    study.main(args)  # every stage is finished: nothing runs again
    again = (tmp_path / "timings.jsonl").read_text().splitlines()
    assert len(again) == len(stages)
    # --table-only with a seed that never trained: nothing runs, the table holds the finished seed
    part = study.main(args[:args.index("--seeds") + 2] + ["1"] + args[args.index("--seeds") + 2:] + ["--table-only"])
    assert part["tasks"]["BagbcOpenDrawer-v1"]["seeds_finished"] == [0]
    assert (tmp_path / "timings.jsonl").read_text().splitlines() == again
