"""The distillation study (benchmarks/distill_study.py) end to end at a tiny size, and its statistics."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "distill_study.py"


def _study():
    sys.path.insert(0, str(SCRIPT.parent))  # its `common` helpers
    spec = importlib.util.spec_from_file_location("distill_study", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_paired_difference_brackets_the_truth():
    study = _study()
    rng = np.random.default_rng(0)
    a = (rng.random(400) < 0.6).astype(float)
    b = np.where(rng.random(400) < 0.5, a, (rng.random(400) < 0.3).astype(float))  # paired: shares half of a
    d, lo, hi = study.paired_difference(a, b)
    assert lo < d < hi and lo > 0 and abs(d - (a.mean() - b.mean())) < 1e-12
    d, lo, hi = study.paired_difference(a, a)
    assert d == 0 and lo == hi == 0  # the same episodes: no difference, none in any resample


def test_study_runs_end_to_end_and_reuses_finished_stages(tmp_path):
    """On the demo's untrimmed data (--keep-idle-start), two of the variants (the suite's time):
    DAgger, and the student that learns from the trimmed demonstrations the study converts."""
    study = _study()
    args = ["--demo", str(tmp_path / "demo"), "--out", str(tmp_path / "study"), "--episodes", "2",
            "--val-episodes", "1", "--tiny", "--keep-idle-start", "--variants", "student-dagger", "student-trimmed"]
    res = study.main(args)
    assert res["chosen"] in study.VARIANTS and set(res["validation"]) == {"student-dagger", "student-trimmed"}
    manifest = json.loads((tmp_path / "demo" / "dataset" / "manifest.json").read_text())
    assert not res["drop_idle_start"] and "dropped_idle_start" not in manifest  # the teacher's data as converted
    trimmed = tmp_path / "study" / "data-trimmed"
    assert json.loads((trimmed / "manifest.json").read_text())["dropped_idle_start"]["frames"] > 0
    student = json.loads((tmp_path / "study" / "student-trimmed" / "model" / "model.json").read_text())
    assert [d["path"] for d in student["datasets"]] == [str(trimmed)]  # its frames: the trimmed ones
    assert student["distilled_from"]["members"] == 2
    assert not (tmp_path / "study" / "student-clean").exists()
    names = [r["policy"] for r in res["test"]]
    assert names == ["single", "ensemble2", res["chosen"]]
    assert all(r["episodes"] == 2 and r["latency_ms"] > 0 for r in res["test"])
    assert set(res["differences"]) == {f"{res['chosen']} - ensemble2", f"{res['chosen']} - single"}
    assert (tmp_path / "study" / "student-dagger" / "dagger" / "round_0.npz").exists()
    stages = (tmp_path / "study" / "timings.jsonl").read_text()
    study.main(args)  # everything is reused: no stage runs again
    assert (tmp_path / "study" / "timings.jsonl").read_text() == stages
    assert (tmp_path / "study" / "table.md").read_text().count("| ") > 10
