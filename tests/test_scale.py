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
from conftest import TINY_MODEL, run_cli

ray = pytest.importorskip("ray")


def _args(data, out, *extra):
    return ["train", "--data", str(data), "--out", str(out), "--preset", "cpu-small", "--batch-size", "16",
            "--members", "2", "--augment", "True", *TINY_MODEL, *extra]


def _weights(run: Path) -> dict:
    from safetensors.torch import load_file

    return load_file(str(run / "model" / "model.safetensors"))


def _assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        # the stacked kernels of one process sum in another order than two 1-member runs:
        # equal up to float32 rounding, not bit for bit
        torch.testing.assert_close(a[k], b[k], atol=1e-5, rtol=1e-5, msg=k)


@pytest.fixture(scope="module")
def reference(pick_small, tmp_path_factory):
    run = tmp_path_factory.mktemp("ref") / "run"
    r = run_cli(*_args(pick_small, run, "--steps", "240", "--checkpoint-every", "40", "--log-every", "40"))
    assert r.returncode == 0, r.stderr
    return run


def test_two_workers_give_the_single_process_weights(pick_small, reference, tmp_path):
    run = tmp_path / "ray"
    r = run_cli(*_args(pick_small, run, "--steps", "240", "--checkpoint-every", "40", "--log-every", "40",
                       "--ray", "local", "--ray-workers", "2"))
    assert r.returncode == 0, r.stderr
    _assert_same(_weights(reference), _weights(run))
    meta = json.loads((run / "run.json").read_text())
    assert meta["ray_workers"] == 2 and meta["shares"] == [[0, 1], [1, 2]]
    assert (run / "members" / "000-000.log").exists() and (run / "members" / "001-001.log").exists()
    assert json.loads((run / "model" / "model.json").read_text())["model_config"]["members"] == 2
    # the assembled model evaluates like any other
    r = run_cli("eval", str(run), "--episodes", "1", "--max-steps", "3")
    assert r.returncode == 0, r.stderr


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
    _assert_same(_weights(reference), _weights(run))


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
    assert (out / "members=2" / "cell.log").exists()
    before = (out / "members=2" / "run" / "model" / "model.safetensors").stat().st_mtime
    r = run_cli("sweep", str(grid), "--data", str(pick_small), "--out", str(out))  # a re-run skips done cells
    assert r.returncode == 0, r.stderr
    assert (out / "members=2" / "run" / "model" / "model.safetensors").stat().st_mtime == before
    r = run_cli("sweep", "no-such-grid")
    assert r.returncode == 2 and "ready-made grids" in r.stderr
