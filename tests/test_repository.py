"""The repository holds code and small results: binaries only under results/, results/ within its
budget, every results page and the README's headline regenerated identically from the records."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from conftest import run_cli

ROOT = Path(__file__).resolve().parents[1]
BINARY = (".h5", ".hdf5", ".safetensors", ".pt", ".npy", ".npz")
BUDGET_MB = 25


def _tracked() -> list[str]:
    r = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip("not a git checkout")
    return r.stdout.splitlines()


def test_binaries_live_only_under_results_and_results_fit_the_budget():
    files = _tracked()
    stray = [f for f in files if f.endswith(BINARY) and not f.startswith("results/")]
    assert not stray, f"tracked binaries outside results/: {stray[:5]}"
    assert not [f for f in files if f.endswith(".h5")], "raw demonstrations or datasets are tracked"
    assert not [f for f in files if f.endswith("trainer.pt") or "/checkpoints/" in f], "trainer state is tracked"
    size = sum((ROOT / f).stat().st_size for f in files if f.startswith("results/") and (ROOT / f).exists())
    assert size <= BUDGET_MB * 2**20, f"results/ holds {size / 2**20:.1f} MB, over {BUDGET_MB} MB"


def test_nothing_tracked_is_ignored():
    r = subprocess.run(["git", "ls-files", "--cached", "--ignored", "--exclude-standard"], cwd=ROOT,
                       capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "", f"force-added past .gitignore: {r.stdout.split()[:5]}"


def _pages() -> list[Path]:
    return sorted(p for p in (ROOT / "docs" / "results").glob("*.md") if (ROOT / "results" / p.stem / "study.json").exists())


def test_every_results_page_regenerates_identically_from_its_record(tmp_path):
    pages = _pages()
    assert {p.stem for p in pages} >= {"bagging", "bagging-grid", "cabinets", "mobile"}
    for page in pages:
        rec = tmp_path / page.stem
        shutil.copytree(ROOT / "results" / page.stem, rec)
        r = run_cli("study", "report", str(rec), "--page", str(tmp_path / page.name))
        assert r.returncode == 0, r.stderr
        assert (tmp_path / page.name).read_text() == page.read_text(), f"{page} is not what its record gives"


def test_every_gauge_page_regenerates_identically_from_its_record():
    import json

    from bagbc.experiments.gauge import gauge_page

    pages = sorted((ROOT / "docs" / "results").glob("gauge-*.md"))
    assert pages, "the gauges' pages (docs/results/gauge-*.md) are missing"
    for page in pages:
        record = json.loads((ROOT / "results" / page.stem / "gauge.json").read_text())
        assert gauge_page(record) == page.read_text(), f"{page} is not what its record gives"


def test_the_readme_headline_is_the_records_table():
    from bagbc.report.page import headline
    import json

    text = (ROOT / "README.md").read_text()
    block = text.split("<!-- headline -->\n", 1)[1].split("<!-- /headline -->", 1)[0].strip()
    records = [json.loads((ROOT / "results" / n / "study.json").read_text()) for n in ("cabinets", "mobile")]
    assert block == headline(records)
    assert len(text.splitlines()) <= 250


def test_no_function_in_the_library_is_longer_than_60_lines():
    """A function does one step; a longer one is split along the steps it already comments."""
    import ast

    long = []
    for path in sorted((ROOT / "src" / "bagbc").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno >= 60:
                long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1} lines)")
    assert not long, long


def _benchmarks():
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import common
    import speed_page

    return common, speed_page


def test_a_kept_figure_lands_on_the_speed_page_with_what_made_it(tmp_path, monkeypatch):
    common, speed_page = _benchmarks()
    record = tmp_path / "speed.json"
    monkeypatch.setattr(common, "RECORD", record)
    monkeypatch.setattr(common, "BENCH", "bench_eval")
    common.report("reset drawer", unfrozen_s=0.25, frozen_s=0.05, ratio=5.0)
    common.report("reset drawer", unfrozen_s=0.30, frozen_s=0.05, ratio=6.0)  # the newest figures replace
    common.report("other", same=True)
    import json

    kept = json.loads(record.read_text())["measurements"]
    assert set(kept) == {"reset drawer", "other"} and kept["reset drawer"]["figures"]["ratio"] == 6.0
    assert kept["reset drawer"]["command"].startswith("python benchmarks/") and kept["other"]["commit"]
    page = speed_page.speed_page(json.loads(record.read_text()))
    row = next(line for line in page.splitlines() if line.startswith("| reset drawer"))
    assert "ratio 6" in row and kept["reset drawer"]["date"] in row and "## bench_eval" in page
    assert "Evaluation: env steps/s" in page  # the benchmark's own summary heads its table
    assert common.bench_command(["benchmarks/bench_eval.py", "reset", "--record", "r.json"]) == \
        "python benchmarks/bench_eval.py reset"


def test_the_speed_page_regenerates_identically_from_its_record():
    import json

    _, speed_page = _benchmarks()
    record, page = ROOT / "results" / "speed" / "speed.json", ROOT / "docs" / "results" / "speed.md"
    assert record.exists() and page.exists(), "the speed record or its page is missing"
    assert speed_page.speed_page(json.loads(record.read_text())) == page.read_text(), f"{page} is not what {record} gives"


def test_a_record_made_by_changed_code_says_so(tmp_path):
    """provenance() names the commit, and marks it "+changes" when the package's code differs."""
    import os
    import sys

    _tracked()
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", "--no-hardlinks", str(ROOT), str(clone)], check=True)
    env = {**os.environ, "PYTHONPATH": str(clone / "src")}

    def commit() -> str:
        ask = "from bagbc.experiments.runner import provenance; print(provenance('x')['commit'])"
        return subprocess.run([sys.executable, "-c", ask], env=env, capture_output=True, text=True,
                              check=True).stdout.strip()

    head = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=clone, capture_output=True,
                          text=True).stdout.strip()
    (clone / "results" / "speed" / "speed.json").write_text("{}")  # a record rewritten beside the code
    assert commit() == head
    with open(clone / "src" / "bagbc" / "stats.py", "a") as f:
        f.write("\n# changed\n")
    assert commit() == head + "+changes"
