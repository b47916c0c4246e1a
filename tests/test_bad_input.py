"""Every user mistake gives one clear error line, a non-zero exit, and no dataset that looks complete."""

from __future__ import annotations

import json
import os
import sys
import shutil

import pytest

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
    # through the real entry point (a fresh interpreter): the exit status and stderr a shell sees
    _assert_clean_failure(run_cli("convert", str(h5), "--out", str(out), isolated=True), out, "corrupt")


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


# -- issue 12: guarded overwrites, strict arguments, verified data, no tracebacks, no leftovers ---

from conftest import TINY_MODEL  # noqa: E402


def _train(data, out, *extra):
    return run_cli("train", "--data", str(data), "--out", str(out), "--batch-size", "8", "--steps", "4",
                   *TINY_MODEL, *extra)


def _copy_ds(src, dst):
    shutil.copytree(src, dst)
    return dst


def _rehash(ds):
    """Make the manifest's content hash match the (edited) arrays, as if converted that way."""
    from bagbc.data.format import content_hash

    m = json.loads((ds / "manifest.json").read_text())
    m["content_hash"] = content_hash(ds)
    (ds / "manifest.json").write_text(json.dumps(m))


def test_overwrite_never_deletes_an_input(pick_small, pick_raw, tmp_path):
    ds = _copy_ds(pick_small, tmp_path / "ds")
    before = sorted(p.name for p in ds.iterdir())
    for out in (ds, ds / "run"):
        _assert_clean_failure(_train(ds, out, "--overwrite"), None, "the input")
        assert sorted(p.name for p in ds.iterdir()) == before
    h5 = _copy_raw(pick_raw, tmp_path / "rawdir")
    r = run_cli("convert", str(h5), "--out", str(h5.parent), "--overwrite")
    _assert_clean_failure(r, None, "contains the input")
    assert h5.exists() and h5.with_suffix(".json").exists()
    # an output that is a file is refused before the work, not after it
    blocker = tmp_path / "file"
    blocker.write_text("keep")
    _assert_clean_failure(run_cli("convert", str(h5), "--out", str(blocker), "--overwrite"), None, "is a file")
    assert blocker.read_text() == "keep"
    # --overwrite replaces only what bagbc made
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep")
    _assert_clean_failure(_train(pick_small, other, "--overwrite"), None, "not a bagbc run folder")
    _assert_clean_failure(run_cli("convert", str(h5), "--out", str(other), "--overwrite"), None, "not a bagbc dataset")
    assert (other / "notes.txt").read_text() == "keep"


def test_bad_training_numbers_give_one_line_and_no_run_folder(pick_small, tmp_path):
    for args, needle in [(("--log-every", "0"), "--log-every"), (("--checkpoint-every", "0"), "--checkpoint-every"),
                         (("--lr", "-0.001"), "--lr must be positive")]:
        out = tmp_path / "run"
        _assert_clean_failure(_train(pick_small, out, *args), out, needle)


def test_damaged_datasets_are_refused_in_one_line(pick_small, tmp_path):
    import h5py
    import numpy as np

    # a per-frame array of the wrong length
    short = _copy_ds(pick_small, tmp_path / "short")
    with h5py.File(short / "data.h5", "r+") as f:
        a = f["frames/action"][()]
        del f["frames/action"]
        f["frames/action"] = a[:-3]
    out = tmp_path / "run-short"
    _assert_clean_failure(_train(short, out), out, "frames/action has")
    # actions corrupted after conversion: the content hash says so, and the failed run leaves nothing
    big = _copy_ds(pick_small, tmp_path / "big")
    with h5py.File(big / "data.h5", "r+") as f:
        f["frames/action"][:5] = 1e6
    out = tmp_path / "run-big"
    _assert_clean_failure(_train(big, out), out, "content hash")
    # a corrupt compressed chunk
    bad = _copy_ds(pick_small, tmp_path / "chunk")
    with h5py.File(bad / "data.h5", "r") as f:
        info = f["frames/xyz"].id.get_chunk_info(1)
    with open(bad / "data.h5", "r+b") as fh:
        fh.seek(info.byte_offset)
        fh.write(np.random.default_rng(0).bytes(info.size))
    _assert_clean_failure(run_cli("inspect", str(bad)), None, "corrupt")
    out = tmp_path / "run-chunk"
    _assert_clean_failure(_train(bad, out), out, "corrupt")


def test_verification_is_remembered_and_forced(pick_small, tmp_path):
    import os

    cache = tmp_path / "cache"
    env = dict(os.environ, XDG_CACHE_HOME=str(cache))
    from bagbc.data import Dataset

    old = os.environ.get("XDG_CACHE_HOME")
    os.environ["XDG_CACHE_HOME"] = str(cache)
    try:
        assert Dataset(pick_small).verify() == 0.0  # opening verified it; the second call remembers
        assert len(list((cache / "bagbc" / "verified").iterdir())) == 1
    finally:
        if old is None:
            del os.environ["XDG_CACHE_HOME"]
        else:
            os.environ["XDG_CACHE_HOME"] = old
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "bagbc.cli", "inspect", str(pick_small), "--verify", "--png",
                        str(tmp_path / "f.png")], capture_output=True, text=True, env=env)
    assert r.returncode == 0 and "content hash verified" in r.stdout and "MB/s" in r.stdout, r.stderr


def test_actions_outside_the_bounds_warn(pick_small, tmp_path):
    ds = _copy_ds(pick_small, tmp_path / "ds")
    m = json.loads((ds / "manifest.json").read_text())
    m["action_high"][0] = m["action_low"][0] + 1e-6  # the env's bounds narrower than the recorded actions
    (ds / "manifest.json").write_text(json.dumps(m))
    r = run_cli("inspect", str(ds), "--png", str(tmp_path / "f.png"))
    assert r.returncode == 0 and "bagbc: warning:" in r.stderr and "action bounds" in r.stderr


def test_resume_refuses_typed_values_keeps_log_every_and_logs_once(pick_small, tmp_path):
    run = tmp_path / "run"
    r = run_cli("train", "--data", str(pick_small), "--out", str(run), "--batch-size", "8", "--steps", "10",
                "--checkpoint-every", "5", "--log-every", "2", "--seed", "7", *TINY_MODEL)
    assert r.returncode == 0, r.stderr
    _assert_clean_failure(run_cli("train", "--resume", str(run), "--seed", "0"), None, "seed: run has 7, given 0")
    (run / "checkpoints" / "latest").write_text("step_0000005")  # as if killed after step 5's checkpoint
    r = run_cli("train", "--resume", str(run))
    assert r.returncode == 0, r.stderr
    steps = [json.loads(l)["step"] for l in (run / "metrics.jsonl").read_text().splitlines()]
    assert steps == [2, 4, 6, 8, 10]  # the run's --log-every, each row once


def test_collect_strict_counts_and_stale_leftovers(tmp_path):
    out = tmp_path / "c"
    _assert_clean_failure(run_cli("collect", "--env", "PickCube-v1", "--max-attempts", "0", "--out", str(out)), out,
                          "--max-attempts must be at least 1")
    _assert_clean_failure(run_cli("collect", "--env", "PickCube-v1", "--episodes", "2", "--max-attempts", "1",
                                  "--out", str(out)), out, "--allow-fewer")
    out.mkdir()
    stale = out / ".bagbc-collect-PickCube-v1-999999999-1"  # a killed collection's (no such pid)
    stale.mkdir()
    r = run_cli("collect", "--env", "PickCube-v1", "--episodes", "2", "--max-attempts", "1", "--allow-fewer",
                "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert (out / "PickCube-v1.h5").exists() and not stale.exists()
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []


def test_collect_with_fewer_demonstrations_fails_and_writes_nothing(tmp_path, monkeypatch):
    import dataclasses

    import pytest

    import bagbc.tasks
    from bagbc.collect.collect import CollectConfig, collect
    from bagbc.errors import UserError

    real = bagbc.tasks.get_task

    def flaky(env_id):
        task = real(env_id)
        return dataclasses.replace(task, expert=lambda env, seed: task.expert(env, seed=seed) if seed == 0 else -1)

    monkeypatch.setattr(bagbc.tasks, "get_task", flaky)
    out = tmp_path / "c"
    with pytest.raises(UserError, match="only 1 of 2"):
        collect(CollectConfig(env="PickCube-v1", episodes=2, max_attempts=2, out=out))
    assert not out.exists()


def test_convert_removes_stale_partials(pick_raw, tmp_path):
    """The check convert makes before its work removes what killed conversions to the same output left."""
    import os

    from bagbc.convert.convert import check_output

    stale = tmp_path / "ds.partial-999999999-1"  # no such pid
    live = tmp_path / f"ds.partial-{os.getpid()}-1"  # a conversion still running
    other = tmp_path / "other.partial-999999999-1"  # another output's
    for p in (stale, live, other):
        p.mkdir()
    check_output(tmp_path / "ds", pick_raw, overwrite=False)
    assert not stale.exists() and live.exists() and other.exists()


def test_bad_sweep_grids_name_file_and_cell(tmp_path):
    g = tmp_path / "g.yaml"
    g.write_text("base: {steps: 10\ngrid: [\n")
    r = run_cli("sweep", str(g), "--dry-run")
    _assert_clean_failure(r, None, str(g))
    assert len(r.stderr.strip().splitlines()) == 1 and "line" in r.stderr
    g.write_text(json.dumps({"grid": {"members": [1, 2]}, "base": {"stepz": 3}}))
    _assert_clean_failure(run_cli("sweep", str(g), "--dry-run"), None, "cell members=1")
    import pytest

    from bagbc.errors import UserError
    from bagbc.scale.sweep import SweepConfig, sweep

    for grid, needle in [({"grid": {"log_every": [5, 0]}}, "cell log_every=0: --log-every"),
                         ({"grid": {"preset": ["cpu-small", "nope"]}}, "cell preset=nope: unknown training preset"),
                         ({"grid": {"members": [1]}, "eval": {"episode": 3}}, "eval has unknown key"),
                         ({"grid": {"members": [1]}, "eval": {"seeds": [1, 1]}}, "repeats 1"),
                         ({"grid": {"members": [1]}, "bse": {}}, "unknown top-level key"),
                         ({"grid": {"members": [1]}, "base": {"val_data": None}}, "cell members=1: .*another type"),
                         ({"grid": {"members": [1]}, "base": {"aug": {"xyz": 1}}}, "cell members=1: .*does not know")]:
        g.write_text(json.dumps(grid))
        with pytest.raises(UserError, match=needle):
            sweep(SweepConfig(grid=str(g), dry_run=True))
    g.write_text(json.dumps({"grid": {"members": [1, 2]}}))
    r = run_cli("sweep", str(g), "--dry-run")
    assert r.returncode == 0 and "2 cells valid" in r.stdout, r.stderr


def test_demo_refuses_a_dataset_converted_the_other_way(pick_dataset, tmp_path):
    """A demo folder's dataset is reused only if it was trimmed (--drop-idle-start) as asked."""
    (tmp_path / "dataset").mkdir()
    shutil.copy(pick_dataset / "manifest.json", tmp_path / "dataset" / "manifest.json")  # untrimmed
    r = run_cli("demo", "--out", str(tmp_path), "--drop-idle-start")
    _assert_clean_failure(r, None, "converted without --drop-idle-start")
    assert not (tmp_path / "demos").exists()  # refused before collecting anything


def test_help_into_a_closed_pipe_gives_no_traceback():
    """`bagbc convert --help | head`: a reader that leaves early; bagbc stops quietly (here the reader
    leaves before bagbc writes anything, so the write always meets a closed pipe)."""
    import subprocess

    r = subprocess.run(f"{sys.executable} -m bagbc.cli convert --help | true", shell=True, capture_output=True,
                       text=True, env={**os.environ, "COLUMNS": "80"})
    assert "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr, r.stderr


def test_every_help_reads_as_plain_text(capsys, monkeypatch):
    """--help is for users: no reStructuredText roles or double backquotes from the docstrings."""
    import re

    from bagbc.cli import _commands, main

    monkeypatch.setenv("COLUMNS", "200")
    for argv in [[]] + [[name] for name in _commands()]:
        with pytest.raises(SystemExit):
            main([*argv, "--help"])
        out = capsys.readouterr().out
        assert "usage: bagbc" in out, argv
        markup = re.findall(r"``[^`]*``|:(?:func|mod|class|meth|attr):`[^`]*`", out)
        assert not markup, (argv, markup)


def test_help_joins_a_docstring_broken_across_source_lines(capsys, monkeypatch):
    """A field's help is its docstring as running text: the source's line breaks (continuation lines
    indented, as every attribute docstring's are) do not break the help's lines."""
    from bagbc.cli import main, unwrap

    monkeypatch.setenv("COLUMNS", "1000")  # so wide that the terminal never wraps a line
    with pytest.raises(SystemExit):
        main(["distill", "--help"])
    out = capsys.readouterr().out
    assert "its run.json), a checkpoint or a model folder" in out  # the teacher's docstring, lines 1-2
    assert "the teacher's own training datasets). Other datasets" in out  # --data, lines 1-2
    assert unwrap("one\n    two\n\n    - a\n    - b\n    c") == "one two\n\n- a\n- b c"


def test_help_gives_no_default_hint_where_the_help_says_the_default(capsys, monkeypatch):
    """An option whose help says what its default means shows no "(default: None)" after it; an
    option whose help does not keeps tyro's hint."""
    from bagbc.cli import main

    monkeypatch.setenv("COLUMNS", "1000")
    with pytest.raises(SystemExit):
        main(["study", "--help"])
    lines = capsys.readouterr().out.splitlines()
    said = next(line for line in lines if "--plan: minutes to train one member" in line)
    assert "Default: measured" in said and "(default: None)" not in said, said
    plain = next(line for line in lines if "tabulate the training seeds whose stages have all finished" in line)
    assert "(default: False)" in plain, plain


def test_help_shows_an_unset_option_s_form_without_none_and_no_empty_default(capsys, monkeypatch):
    """An option that may be left unset reads ``--out PATH`` (not ``{None}|PATH``), a pair of
    numbers ``INT INT``, a positional list no "(default: )"; a choice keeps its braces."""
    from bagbc.cli import main

    monkeypatch.setenv("COLUMNS", "1000")
    out = {}
    for command in ("study", "convert", "inspect"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        out[command] = capsys.readouterr().out
    every = "\n".join(out.values())
    assert "{None}" not in every and "(default: )" not in every
    assert "--out PATH " in out["study"] and "--member-minutes FLOAT " in out["study"]
    assert "--obs.camera INT INT " in out["convert"]
    assert "usage: bagbc inspect [-h] [INSPECT OPTIONS] [PATH]" in out["inspect"]
    assert "{run,report,headline}" in out["study"]
