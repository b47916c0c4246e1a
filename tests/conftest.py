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


#: A model small enough to train in seconds in tests.
TINY_MODEL = ["--model.pn-hidden", "32", "--model.embed-dim", "32", "--model.heads", "2", "--model.head-dim", "16",
              "--model.mlp-dim", "64", "--model.blocks", "1", "--model.head-hidden", "32"]


def run_cli(*args: str, timeout: float = 600, isolated: bool = False) -> subprocess.CompletedProcess:
    """Run the real ``bagbc`` command line: ``bagbc.cli.main`` in this process with its output
    captured (an interpreter start, ~3 s with torch and ManiSkill3, saved ~90 times a suite), or a
    fresh ``python -m bagbc.cli`` with ``isolated=True`` or ``--ray`` (Ray's state is per process).
    An exception that escapes ``main`` is written as Python would (a traceback, exit status 1), so
    tests that refuse tracebacks see them either way."""
    if isolated or "--ray" in args:  # Ray's state (ray.init, its workers) belongs to one process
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
