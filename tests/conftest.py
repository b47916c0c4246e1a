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


def run_cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run the real ``bagbc`` command line."""
    env = dict(os.environ, BAGBC_PROGRESS="0")
    return subprocess.run(
        [sys.executable, "-m", "bagbc.cli", *args], capture_output=True, text=True, timeout=timeout, env=env
    )
