"""Every user mistake gives one clear error line, a non-zero exit, and no dataset that looks complete."""

from __future__ import annotations

import json
import shutil

from conftest import run_cli


def _copy_raw(pick_raw, dst):
    dst.mkdir(parents=True, exist_ok=True)
    h5 = dst / "raw.h5"
    shutil.copy(pick_raw, h5)
    shutil.copy(pick_raw.with_suffix(".json"), dst / "raw.json")
    return h5


def _assert_clean_failure(r, out, needle):
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [l for l in r.stderr.strip().splitlines() if l.strip()]
    assert lines[-1].startswith("bagbc: error:") and needle in lines[-1], r.stderr
    assert "Traceback" not in r.stderr
    if out is not None:
        assert not out.exists()
        assert not list(out.parent.glob(out.name + ".partial-*"))


def _edit_json(h5, fn):
    p = h5.with_suffix(".json")
    meta = json.loads(p.read_text())
    fn(meta)
    p.write_text(json.dumps(meta))


def test_truncated_h5(pick_raw, tmp_path):
    h5 = _copy_raw(pick_raw, tmp_path)
    data = h5.read_bytes()
    h5.write_bytes(data[: len(data) // 2])
    out = tmp_path / "ds"
    _assert_clean_failure(run_cli("convert", str(h5), "--out", str(out)), out, "corrupt")


def test_json_that_does_not_match(pick_raw, tmp_path):
    h5 = _copy_raw(pick_raw, tmp_path)
    _edit_json(h5, lambda m: m["episodes"][1].update(elapsed_steps=3))
    out = tmp_path / "ds"
    _assert_clean_failure(run_cli("convert", str(h5), "--out", str(out)), out, "does not match")


def test_unknown_env_id(pick_raw, tmp_path):
    h5 = _copy_raw(pick_raw, tmp_path)
    _edit_json(h5, lambda m: m["env_info"].update(env_id="PickCub-v1"))
    out = tmp_path / "ds"
    _assert_clean_failure(run_cli("convert", str(h5), "--out", str(out)), out, "unknown env id")


def test_unconvertible_control_mode(pick_raw, tmp_path):
    out = tmp_path / "ds"
    r = run_cli("convert", str(pick_raw), "--out", str(out), "--control-mode", "pd_joint_pos_vel")
    _assert_clean_failure(r, out, "cannot convert")


def test_zero_successful_episodes(pick_raw, tmp_path):
    h5 = _copy_raw(pick_raw, tmp_path)
    _edit_json(h5, lambda m: [e.update(success=False) for e in m["episodes"]])
    out = tmp_path / "ds"
    _assert_clean_failure(run_cli("convert", str(h5), "--out", str(out)), out, "no successful episodes")


def test_output_exists(pick_raw, pick_dataset):
    before = sorted(p.name for p in pick_dataset.iterdir())
    r = run_cli("convert", str(pick_raw), "--out", str(pick_dataset))
    _assert_clean_failure(r, None, "exists")
    assert sorted(p.name for p in pick_dataset.iterdir()) == before


def test_collect_split_that_the_task_does_not_have(tmp_path):
    r = run_cli("collect", "--env", "PickCube-v1", "--split", "test", "--out", str(tmp_path / "a"))
    _assert_clean_failure(r, tmp_path / "a", "has no object splits")
    r = run_cli("collect", "--env", "BagbcOpenDrawer-v1", "--split", "holdout", "--out", str(tmp_path / "b"))
    _assert_clean_failure(r, tmp_path / "b", "--split must be one of train, val, test")
    r = run_cli("collect", "--env", "BagbcOpenDrawer-v1", "--split", "test", "--env-kwargs", '{"split": "train"}',
                "--out", str(tmp_path / "c"))
    _assert_clean_failure(r, tmp_path / "c", "contradicts")


def test_collect_unknown_env_and_existing_output(pick_raw):
    _assert_clean_failure(run_cli("collect", "--env", "NoSuchTask-v9", "--out", "/tmp/x"), None, "unknown env id")
    r = run_cli("collect", "--env", "PickCube-v1", "--episodes", "1", "--out", str(pick_raw.parent))
    _assert_clean_failure(r, None, "exists")


def test_not_a_dataset(tmp_path):
    _assert_clean_failure(run_cli("inspect", str(tmp_path)), None, "not a bagbc dataset")


def test_missing_json(pick_raw, tmp_path):
    h5 = _copy_raw(pick_raw, tmp_path)
    h5.with_suffix(".json").unlink()
    _assert_clean_failure(run_cli("convert", str(h5), "--out", str(tmp_path / "ds")), tmp_path / "ds", ".json")


def test_trajectory_without_env_states_is_replayed(pick_raw, tmp_path):
    """Trajectories made elsewhere may hold actions only: they are replayed to recover the states."""
    import h5py

    from bagbc.data import Dataset

    h5 = _copy_raw(pick_raw, tmp_path)
    with h5py.File(h5, "r+") as f:
        for k in list(f.keys()):
            del f[k]["env_states"]
    _edit_json(h5, lambda m: m.update(episodes=m["episodes"][:1]))
    out = tmp_path / "ds"
    r = run_cli("convert", str(h5), "--out", str(out), "--obs.points", "128")
    assert r.returncode == 0, r.stderr
    ds = Dataset(out)
    assert ds.num_episodes == 1 and ds.num_frames == json.loads(h5.with_suffix(".json").read_text())["episodes"][0]["elapsed_steps"]
