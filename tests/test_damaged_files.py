"""Every metadata file bagbc reads, damaged in each way a file can be (missing, empty, truncated,
of the wrong JSON type), read by the code that reads it: one line naming the file, never a
traceback; and a write that fails (a full disk) is one line and leaves no temporary behind."""

from __future__ import annotations

import errno
import shutil
from pathlib import Path

import pytest
from conftest import TINY_MODEL, run_cli

from bagbc.errors import UserError

TINY = Path(__file__).resolve().parent.parent / "experiments" / "tiny-bagging.yaml"


@pytest.fixture(scope="module")
def made(pick_small, tmp_path_factory):
    """A tiny run with two checkpoints and one evaluation, its dataset, and a study record."""
    base = tmp_path_factory.mktemp("damaged")
    run = base / "run"
    r = run_cli("train", "--data", str(pick_small), "--out", str(run), "--preset", "cpu-small", "--batch-size", "8",
                "--steps", "4", "--checkpoint-every", "2", "--val-fraction", "0", *TINY_MODEL)
    assert r.returncode == 0, r.stderr
    r = run_cli("eval", str(run), "--episodes", "1", "--max-steps", "2")
    assert r.returncode == 0, r.stderr
    from bagbc.experiments.config import load_study
    from bagbc.files import write_json_atomic

    record = base / "record"
    write_json_atomic(record / "study-config.json", load_study(TINY).to_dict())
    write_json_atomic(record / "study.json", {"name": "tiny-bagging"})
    return {"run": run, "data": pick_small, "record": record}


def _readers(where: dict) -> dict:
    """file (relative to a copy of the fixture) -> the call that reads it."""
    from bagbc.data import Dataset
    from bagbc.experiments.runner import load_record
    from bagbc.policy import Policy
    from bagbc.report.report import load_run
    from bagbc.train.checkpoint import load_checkpoint
    from bagbc.train.config import train_config
    from bagbc.train.run import prepare_run

    run, data = where["run"], where["data"]
    return {
        "run/model/model.json": lambda: Policy.load(run),
        "run/checkpoints/step_0000002/model/model.json": lambda: load_checkpoint(run / "checkpoints/step_0000002", "cpu"),
        "run/checkpoints/step_0000002/trainer.pt": lambda: load_checkpoint(run / "checkpoints/step_0000002", "cpu"),
        "run/run.json": lambda: prepare_run(train_config(resume=run)),
        "run/eval/PickCube-v1-all-1ep-seeds0-2-steps-once/results.json": lambda: load_run(run),
        "data/manifest.json": lambda: Dataset(data, verify=False),
        "data/stats.json": lambda: Dataset(data, verify=False),
        "record/study-config.json": lambda: load_record(where["record"]),
    }


DAMAGE = {
    "missing": lambda p: p.unlink(),
    "empty": lambda p: p.write_bytes(b""),
    "truncated": lambda p: p.write_bytes(p.read_bytes()[: max(1, len(p.read_bytes()) // 2)]),
    "wrong type": lambda p: p.write_text("[1, 2, 3]"),
}


@pytest.mark.parametrize("damage", list(DAMAGE))
@pytest.mark.parametrize("kind", ["run/model/model.json", "run/checkpoints/step_0000002/model/model.json",
                                  "run/checkpoints/step_0000002/trainer.pt", "run/run.json",
                                  "run/eval/PickCube-v1-all-1ep-seeds0-2-steps-once/results.json",
                                  "data/manifest.json", "data/stats.json", "record/study-config.json"])
def test_a_damaged_file_is_one_line_naming_it(made, tmp_path, kind, damage):
    if kind.endswith("results.json") and damage == "missing":
        pytest.skip("a run without evaluations is a run to report, not a damaged one")
    copy = {k: tmp_path / k for k in ("run", "data", "record")}
    for k, dest in copy.items():
        shutil.copytree(made[k], dest)
    target = tmp_path / kind
    assert target.exists(), kind
    DAMAGE[damage](target)
    with pytest.raises(UserError) as e:
        _readers(copy)[kind]()
    msg = str(e.value)
    assert "\n" not in msg and target.name in msg, msg


@pytest.mark.parametrize("in_memory", [True, False])
def test_a_damaged_chunk_of_points_is_one_line_naming_the_dataset(made, tmp_path, in_memory):
    import h5py
    import numpy as np

    from bagbc.data import Dataset

    data = tmp_path / "data"
    shutil.copytree(made["data"], data)
    with h5py.File(data / "data.h5", "r") as f:
        chunk = f["frames/xyz"].id.get_chunk_info(0)  # frame 0's compressed points
    with open(data / "data.h5", "r+b") as f:
        f.seek(chunk.byte_offset)
        f.write(b"\xff" * chunk.size)
    ds = Dataset(data, verify=False, in_memory=in_memory)
    with pytest.raises(UserError) as e:
        ds.read(np.array([0]))
    msg = str(e.value)
    assert "\n" not in msg and "data.h5 is corrupt" in msg and "convert the dataset again" in msg, msg


def test_a_full_disk_is_one_line_and_leaves_no_temporary(tmp_path, monkeypatch):
    import builtins

    from bagbc.files import write_json_atomic

    real_open = builtins.open

    class Full:
        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *a):
            self.f.close()

        def write(self, text):
            raise OSError(errno.ENOSPC, "No space left on device")

    def full_open(path, mode="r", *a, **k):
        f = real_open(path, mode, *a, **k)
        return Full(f) if "w" in mode else f

    monkeypatch.setattr(builtins, "open", full_open)
    with pytest.raises(UserError, match="cannot write .*results.json: No space left on device"):
        write_json_atomic(tmp_path / "results.json", {"a": 1})
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []


def test_a_dataset_of_no_frames_is_one_line_for_train_and_inspect(made, tmp_path):
    """Its arrays emptied and its content hash made to match: not a damaged file, an empty one."""
    import json

    import h5py

    from bagbc.data.format import content_hash

    data = tmp_path / "empty"
    shutil.copytree(made["data"], data)
    with h5py.File(data / "data.h5", "a") as f:
        for g in ("episodes", "frames"):
            for k in list(f[g]):
                shape, dtype = (0, *f[g][k].shape[1:]), f[g][k].dtype
                del f[g][k]
                f[g].create_dataset(k, shape=shape, dtype=dtype)
    manifest = json.loads((data / "manifest.json").read_text())
    manifest.update(num_frames=0, num_episodes=0, content_hash=content_hash(data))
    (data / "manifest.json").write_text(json.dumps(manifest))
    for args in (["train", "--data", str(data), "--out", str(tmp_path / "run"), "--steps", "2"], ["inspect", str(data)]):
        r = run_cli(*args)
        assert r.returncode == 2 and "holds no frames" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "run" / "model").exists()


def test_inspect_where_the_picture_cannot_be_written_keeps_the_summary_and_says_where_else(made):
    r = run_cli("inspect", str(made["data"]), "--png", "/proc/bagbc-frame.png")  # unwritable even for root
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "frames" in r.stdout and "give --png PATH" in r.stderr  # the summary printed, then the hint
