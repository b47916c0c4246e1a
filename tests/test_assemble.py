"""bagbc assemble: ensembles stacked from runs trained apart."""

from __future__ import annotations

import json

import pytest
import torch
from conftest import TINY_MODEL, run_cli


def _train(data, out, *extra):
    r = run_cli("train", "--data", str(data), "--out", str(out), "--preset", "cpu-small", "--batch-size", "8",
                "--steps", "5", "--val-fraction", "0", *TINY_MODEL, *extra)
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def singles(pick_small, pull_small, tmp_path_factory):
    base = tmp_path_factory.mktemp("assemble")
    return {"a": _train(pick_small, base / "a", "--seed", "0", "--bootstrap", "True", "--feature-diversity", "True"),
            "b": _train(pick_small, base / "b", "--seed", "1", "--bootstrap", "True", "--feature-diversity", "True"),
            "plain": _train(pick_small, base / "plain", "--seed", "2"),
            "pull": _train(pull_small, base / "pull", "--seed", "3", "--bootstrap", "True", "--feature-diversity", "True")}


def test_an_assembly_acts_as_the_mean_of_its_sources(singles, pick_small, tmp_path):
    from bagbc.data.dataset import Dataset
    from bagbc.policy import Policy

    out = tmp_path / "ens"
    r = run_cli("assemble", str(singles["a"]), str(singles["b"]), "--out", str(out))
    assert r.returncode == 0, r.stderr
    record = json.loads((out / "assembly.json").read_text())
    assert record["members"] == 2 and [s["seed"] for s in record["sources"]] == [0, 1]
    ens, pa, pb = (Policy.load(p) for p in (out, singles["a"], singles["b"]))
    ds = Dataset(pick_small)
    frames = {k: torch.from_numpy(v) for k, v in ds.read(list(range(8))).items()}
    got = ens.act_frames(frames)["action"]
    want = (pa.act_frames(frames)["action"] + pb.act_frames(frames)["action"]) / 2
    assert torch.allclose(got, want, atol=1e-5)
    assert not torch.allclose(pa.act_frames(frames)["action"], pb.act_frames(frames)["action"])
    # it evaluates like any run, its results beside its model
    r = run_cli("eval", str(out), "--episodes", "1", "--max-steps", "2")
    assert r.returncode == 0, r.stderr
    assert json.loads(next((out / "eval").glob("*/results.json")).read_text())["members"] == 2


def test_assemble_refuses_what_cannot_be_one_ensemble(singles, tmp_path):
    def fails(args, needle):
        r = run_cli("assemble", *map(str, args), "--out", str(tmp_path / "x"))
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert not (tmp_path / "x").exists()

    fails([singles["a"], singles["plain"]], "another architecture")  # no diversity basis: another model
    fails([singles["a"], singles["pull"]], "other data")
    fails([singles["a"], singles["a"]], "count twice")
    fails([singles["a"]], "at least two")
    fails([singles["a"], tmp_path / "nothing"], "does not exist")
    r = run_cli("assemble", str(singles["a"]), str(singles["b"]), "--out", str(singles["a"] / "sub"))
    assert r.returncode == 2 and "input" in r.stderr
