"""scripts/system-deps.sh decides without touching the system (BAGBC_SYSDEPS_DRY and its probes):
skip where Vulkan already renders, install where it can, explain where it cannot."""

import os
import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "system-deps.sh"

CASES = [
    (dict(ICD="1", MESA=""), "skip: a GPU's Vulkan driver"),
    (dict(ICD="0", MESA="25.0.7"), "skip: mesa-vulkan-drivers 25.0.7"),
    (dict(ICD="0", MESA="22.3.6", ROOT="1", OS="debian-12"), "install: add bookworm-backports"),
    (dict(ICD="0", MESA="", ROOT="1", OS="debian-13", CANDIDATE="25.0.7"), "install: apt-get update"),
    (dict(ICD="0", MESA="", ROOT="1", OS="ubuntu-24.04", CANDIDATE="24.0.5"), "explain: ubuntu-24.04's packages offer"),
    (dict(ICD="0", MESA="", ROOT="1", OS="ubuntu-22.04", CANDIDATE="23.2.1"), "explain: ubuntu-22.04's packages offer mesa-vulkan-drivers '23.2.1', older than the 24.3"),
    (dict(ICD="0", MESA="", ROOT="0", OS="debian-12"), "explain: bagbc needs a Vulkan driver (found mesa-vulkan-drivers 'none', no GPU driver); ask an administrator"),
]


@pytest.mark.parametrize("probes,want", CASES)
def test_the_decision_for_each_kind_of_machine(probes, want):
    env = dict(os.environ, BAGBC_SYSDEPS_DRY="1", **{f"BAGBC_PROBE_{k}": v for k, v in probes.items()})
    r = subprocess.run(["bash", str(SCRIPT)], capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0 and r.stdout.strip().startswith(want.split(":")[0]) and want in r.stdout, r.stdout
