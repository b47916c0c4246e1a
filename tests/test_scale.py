"""Scaling out with Ray on a local 2-CPU instance (issue 7)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import TINY_MODEL, run_cli, wandb_offline_runs

ray = pytest.importorskip("ray")


def _args(data, out, *extra):
    return ["train", "--data", str(data), "--out", str(out), "--preset", "cpu-small", "--batch-size", "16",
            "--members", "2", "--augment", "True", *TINY_MODEL, *extra]


def _weights(run: Path) -> dict:
    from safetensors.torch import load_file

    return load_file(str(run / "model" / "model.safetensors"))


def _assert_same(a: dict, b: dict, exact: bool = False) -> None:
    assert a.keys() == b.keys()
    for k in a:
        if exact:
            assert torch.equal(a[k], b[k]), k
        else:
            assert torch.allclose(a[k], b[k], atol=1e-5, rtol=1e-5), (k, float((a[k] - b[k]).abs().max()))


def test_two_workers_give_the_single_process_weights(pick_small, tmp_path):
    single = tmp_path / "single"
    r = run_cli(*_args(pick_small, single, "--steps", "30", "--checkpoint-every", "30", "--log-every", "10"))
    assert r.returncode == 0, r.stderr
    run = tmp_path / "ray"
    r = run_cli(*_args(pick_small, run, "--steps", "30", "--checkpoint-every", "30", "--log-every", "10",
                       "--ray", "local", "--ray-workers", "2"))
    assert r.returncode == 0, r.stderr
    # Same seeds, same member streams: the same networks. The stacked kernels of one process add in
    # another order than two 1-member runs, so they agree to float32 rounding, not bit for bit
    # (training amplifies that: compare after a few steps).
    _assert_same(_weights(single), _weights(run))
    meta = json.loads((run / "run.json").read_text())
    assert meta["ray_workers"] == 2 and meta["shares"] == [[0, 1], [1, 2]]
    assert (run / "members" / "000-000.log").exists() and (run / "members" / "001-001.log").exists()
    assert json.loads((run / "model" / "model.json").read_text())["model_config"]["members"] == 2
    # the assembled model evaluates like any other
    r = run_cli("eval", str(run), "--episodes", "1", "--max-steps", "3")
    assert r.returncode == 0, r.stderr


def test_wandb_logs_from_the_driver_only(pick_small, tmp_path, wandb_offline):
    """Issue 14: with --ray, one W&B run (the driver's) gets the merged metrics; the workers log none."""
    run = tmp_path / "ray"
    r = run_cli(*_args(pick_small, run, "--steps", "10", "--checkpoint-every", "10", "--log-every", "5",
                       "--ray", "local", "--ray-workers", "2", "--wandb", "bagbc-test"))
    assert r.returncode == 0, r.stderr
    run_id = json.loads((run / "wandb-run.json").read_text())["id"]
    assert len(list((wandb_offline / "wandb").glob("offline-run-*"))) == 1
    assert not list((run / "members").glob("*/wandb-run.json"))
    [logged] = wandb_offline_runs(wandb_offline, run_id)
    rows = [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines()]
    assert [h["_step"] for h in logged["history"]] == [row["step"] for row in rows] == [5, 10]
    assert [h["loss"] for h in logged["history"]] == pytest.approx([row["loss"] for row in rows])
    assert logged["config"]["ray"] == "local" and logged["config"]["resolved"]["members"] == 2


@pytest.fixture(scope="module")
def reference(pick_small, tmp_path_factory):
    """An uninterrupted 2-worker run."""
    run = tmp_path_factory.mktemp("ref") / "run"
    r = run_cli(*_args(pick_small, run, "--steps", "240", "--checkpoint-every", "40", "--log-every", "40",
                       "--ray", "local", "--ray-workers", "2"))
    assert r.returncode == 0, r.stderr
    return run


def test_a_killed_worker_is_retried_from_its_checkpoint(pick_small, reference, tmp_path):
    run = tmp_path / "killed"
    env = dict(os.environ, BAGBC_PROGRESS="0")
    p = subprocess.Popen([sys.executable, "-m", "bagbc.cli",
                          *_args(pick_small, run, "--steps", "240", "--checkpoint-every", "40", "--log-every", "40",
                                 "--ray", "local", "--ray-workers", "2")],
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    share = run / "members" / "001-001"
    t0 = time.time()
    while not (share / "checkpoints" / "latest").exists() and p.poll() is None and time.time() - t0 < 300:
        time.sleep(0.05)
    assert p.poll() is None, "the run ended before a worker could be killed"
    pid = int((run / "members" / "001-001.pid").read_text())
    other_pid = int((run / "members" / "000-000.pid").read_text())
    os.kill(pid, signal.SIGKILL)
    assert not (share / "model").exists()
    out, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    log = (run / "members" / "001-001.log").read_text()
    assert "resuming members 1..1 from their last checkpoint" in log  # retried, from its checkpoint
    assert int((run / "members" / "001-001.pid").read_text()) != pid
    assert int((run / "members" / "000-000.pid").read_text()) == other_pid  # the other share undisturbed
    assert (run / "members" / "000-000.log").read_text().count("training members") == 1
    _assert_same(_weights(reference), _weights(run), exact=True)  # as if it had never been killed


def test_a_two_cell_sweep_completes_and_reports(pick_small, tmp_path):
    grid = tmp_path / "grid.yaml"
    tiny = dict(zip([a.split(".")[-1].replace("-", "_") for a in TINY_MODEL[::2]], map(int, TINY_MODEL[1::2])))
    grid.write_text(json.dumps({  # JSON is YAML
        "name": "tiny", "base": {"preset": "cpu-small", "steps": 20, "batch_size": 16, "model": tiny},
        "grid": {"members": [1, 2]}, "eval": {"episodes": 1, "seeds": [0], "max_steps": 3},
    }))
    out = tmp_path / "sweep"
    r = run_cli("sweep", str(grid), "--data", str(pick_small), "--out", str(out), "--ray", "local")
    assert r.returncode == 0, r.stderr
    results = json.loads((out / "results.json").read_text())
    assert [c["label"] for c in results] == ["members=1", "members=2"]
    md = (out / "report" / "report.md").read_text()
    assert "members=1" in md and "members=2" in md and "| M |" in md.replace("| # | run | M", "| M |")
    assert "trained 2 member(s)" in (out / "members=2.log").read_text()
    before = (out / "members=2" / "model" / "model.safetensors").stat().st_mtime
    r = run_cli("sweep", str(grid), "--data", str(pick_small), "--out", str(out))  # a re-run skips done cells
    assert r.returncode == 0, r.stderr
    assert (out / "members=2" / "model" / "model.safetensors").stat().st_mtime == before
    # changed settings: every cell is retrained, never silently reused (issue 12.3)
    r = run_cli("sweep", str(grid), "--data", str(pick_small), "--out", str(out), "--steps", "25")
    assert r.returncode == 0, r.stderr
    for cell in ("members=1", "members=2"):
        assert json.loads((out / cell / "run.json").read_text())["resolved"]["steps"] == 25
        assert json.loads((out / cell / "metrics.jsonl").read_text().splitlines()[-1])["step"] == 25
    r = run_cli("sweep", "no-such-grid")
    assert r.returncode == 2 and "ready-made grids" in r.stderr


def test_evaluation_spread_over_ray_workers(pick_small, tmp_path):
    run = tmp_path / "run"
    assert run_cli(*_args(pick_small, run, "--steps", "10")).returncode == 0
    local = run_cli("eval", str(run), "--episodes", "2", "--max-steps", "5", "--out", str(tmp_path / "a"))
    spread = run_cli("eval", str(run), "--episodes", "2", "--max-steps", "5", "--out", str(tmp_path / "b"),
                     "--ray", "local")
    assert local.returncode == 0 and spread.returncode == 0, spread.stderr
    a = json.loads((tmp_path / "a" / "results.json").read_text())["episodes"]
    b = json.loads((tmp_path / "b" / "results.json").read_text())["episodes"]
    assert [e["seed"] for e in a] == [e["seed"] for e in b]
    assert [round(e["return"], 4) for e in a] == [round(e["return"], 4) for e in b]


def test_old_grid_names_are_aliases(capsys):
    from bagbc.scale.sweep import GRID_ALIASES, load_grid

    for old, new in GRID_ALIASES.items():
        assert load_grid(old) == load_grid(new) and load_grid(new)["name"] == new
        assert f"'{old}' is now '{new}'" in capsys.readouterr().err
