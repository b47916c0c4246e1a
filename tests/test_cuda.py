"""The train path on CUDA: device placement of the stacked ensemble, one real training run. Runs
where a CUDA device is present; CI's machines have none, so there it is skipped with the reason."""

import json

import pytest
import torch
from conftest import TINY_MODEL, run_cli

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")


def test_a_stacked_ensemble_trains_and_acts_on_cuda(pick_small, tmp_path):
    from bagbc.data.dataset import Dataset
    from bagbc.policy import Policy

    run = tmp_path / "run"
    r = run_cli("train", "--data", str(pick_small), "--out", str(run), "--steps", "4", "--batch-size", "8",
                "--members", "3", "--device", "cuda", *TINY_MODEL)
    assert r.returncode == 0, r.stderr
    assert json.loads((run / "run.json").read_text())["device"].startswith("cuda")
    policy = Policy.load(run, device="cuda")
    assert all(p.is_cuda for p in policy.model.parameters())
    frames = {k: torch.from_numpy(v) for k, v in Dataset(pick_small).read([0, 1, 2]).items()}
    out = policy.act_frames(frames)
    assert out["action"].is_cuda and out["members"].shape[0] == 3 and torch.isfinite(out["action"]).all()
