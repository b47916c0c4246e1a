"""Shared fixtures: real demonstrations and a real dataset, made once per test session, tiny."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

os.environ.setdefault("BAGBC_PROGRESS", "0")


@pytest.fixture(scope="session")
def workdir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("bagbc")


@pytest.fixture(scope="session")
def pick_raw(workdir) -> Path:
    """Three real PickCube-v1 motion-planner demonstrations in ManiSkill3's format."""
    from bagbc.collect.collect import CollectConfig, collect

    return collect(CollectConfig(env="PickCube-v1", episodes=3, out=workdir / "raw", seed=0))


@pytest.fixture(scope="session")
def pick_dataset(workdir, pick_raw) -> Path:
    """The three demonstrations converted at the default (challenge baseline) point budget."""
    from bagbc.convert.convert import ConvertConfig, convert

    return convert(ConvertConfig(raw=pick_raw, out=workdir / "ds-default", seed=0))


@pytest.fixture(scope="session")
def pick_small(workdir, pick_raw) -> Path:
    """The PickCube demonstrations in pd_ee_delta_pos at a small budget (256 points, 64x64 camera)."""
    from bagbc.convert.convert import ConvertConfig, convert
    from bagbc.sim.observe import ObsConfig

    return convert(ConvertConfig(raw=pick_raw, out=workdir / "ds-small", control_mode="pd_ee_delta_pos",
                                 obs=ObsConfig(points=256, camera=(64, 64))))


@pytest.fixture(scope="session")
def pull_small(workdir) -> Path:
    """Two PullCube-v1 demonstrations, converted like pick_small (same action space and groups)."""
    from bagbc.collect.collect import CollectConfig, collect
    from bagbc.convert.convert import ConvertConfig, convert
    from bagbc.sim.observe import ObsConfig

    raw = collect(CollectConfig(env="PullCube-v1", episodes=2, out=workdir / "raw-pull", seed=0))
    return convert(ConvertConfig(raw=raw, out=workdir / "ds-pull", control_mode="pd_ee_delta_pos",
                                 obs=ObsConfig(points=256, camera=(64, 64))))


@pytest.fixture
def wandb_offline(tmp_path, monkeypatch) -> Path:
    """W&B in offline mode, every file it writes (its settings too) under tmp_path/wandb-dir."""
    pytest.importorskip("wandb", reason="the bagbc[wandb] extra is not installed (make test installs it)")
    d = tmp_path / "wandb-dir"
    d.mkdir()
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_DIR", str(d))
    for var in ("WANDB_CONFIG_DIR", "WANDB_CACHE_DIR", "WANDB_DATA_DIR", "WANDB_ARTIFACT_DIR"):
        monkeypatch.setenv(var, str(d / var.lower()))
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    return d


#: A model small enough to train in seconds in tests.
TINY_MODEL = ["--model.pn-hidden", "32", "--model.embed-dim", "32", "--model.heads", "2", "--model.head-dim", "16",
              "--model.mlp-dim", "64", "--model.blocks", "1", "--model.head-hidden", "32"]


def run_cli(*args: str, timeout: float = 600, isolated: bool = False) -> subprocess.CompletedProcess:
    """Run the real ``bagbc`` command line: ``bagbc.cli.main`` in this process with its output
    captured (an interpreter start, ~3 s with torch and ManiSkill3, saved ~90 times a suite), or a
    fresh ``python -m bagbc.cli`` with ``isolated=True``, ``--ray`` or ``--wandb*`` (their state is per process).
    An exception that escapes ``main`` is written as Python would (a traceback, exit status 1), so
    tests that refuse tracebacks see them either way."""
    # Ray's state (ray.init, its workers) and W&B's session (settings read once per process) belong
    # to one process
    if isolated or "--ray" in args or any(a.startswith("--wandb") for a in args):
        env = dict(os.environ, BAGBC_PROGRESS="0")
        return subprocess.run([sys.executable, "-m", "bagbc.cli", *args], capture_output=True, text=True,
                              timeout=timeout, env=env)
    import contextlib
    import io
    import traceback

    from bagbc.cli import main

    out, err = io.StringIO(), io.StringIO()
    old = os.environ.get("BAGBC_PROGRESS")
    os.environ["BAGBC_PROGRESS"] = "0"
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(list(args))
            except SystemExit as e:  # argparse/tyro usage errors, --help
                code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
            except Exception:  # noqa: BLE001 - shown as the interpreter would show it
                traceback.print_exc()
                code = 1
    finally:
        if old is None:
            os.environ.pop("BAGBC_PROGRESS", None)
        else:
            os.environ["BAGBC_PROGRESS"] = old
    return subprocess.CompletedProcess(["bagbc", *args], code, out.getvalue(), err.getvalue())


def wandb_offline_runs(wandb_dir: Path, run_id: str) -> list[dict]:
    """The offline W&B runs of id ``run_id`` under ``wandb_dir``, oldest first, each read back
    from the transaction log W&B writes (``run-ID.wandb``: a 7-byte ``:W&B`` header, then the
    LevelDB log format, 32 KiB blocks of checksummed chunks, each record a ``wandb_internal``
    protobuf ``Record``): {"name", "config": {key: value}, "history": [{"_step": s, key: value}]}."""
    import json

    from wandb.proto.wandb_internal_pb2 import Record

    def records(path: Path):
        data, block, pos, part = path.read_bytes(), 32768, 7, b""
        assert data[:4] == b":W&B", path
        while pos + 7 <= len(data):
            if block - pos % block < 7:  # a block's tail too short for a chunk header: padding
                pos += block - pos % block
                continue
            length, kind = int.from_bytes(data[pos + 4:pos + 6], "little"), data[pos + 6]
            chunk, pos = data[pos + 7:pos + 7 + length], pos + 7 + length
            if kind == 0:  # zeros up to the block's end
                pos += (block - pos % block) % block
                continue
            part = chunk if kind in (1, 2) else part + chunk  # full, first; middle, last
            if kind in (1, 4):
                rec = Record()
                rec.ParseFromString(part)
                yield rec

    def items(its) -> dict:
        return {(it.key or "/".join(it.nested_key)): json.loads(it.value_json) for it in its}

    out = []
    for path in sorted(Path(wandb_dir).glob(f"wandb/offline-run-*-{run_id}/run-{run_id}.wandb")):
        run = {"name": None, "config": {}, "history": []}
        for rec in records(path):
            kind = rec.WhichOneof("record_type")
            if kind == "run":
                run["name"] = rec.run.display_name
                run["config"].update(items(rec.run.config.update))
            elif kind == "config":
                run["config"].update(items(rec.config.update))
            elif kind == "history":
                run["history"].append(items(rec.history.item))
        out.append(run)
    return out
