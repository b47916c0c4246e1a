"""bagbc doctor: passes on this machine naming its Vulkan device; a renderer made to fail is one
failed line with its fix and a non-zero exit."""

import os
import subprocess
import sys

from conftest import run_cli


def test_doctor_passes_here_and_names_the_renderer():
    r = run_cli("doctor")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "ok   renderer: GPU:" in r.stdout and "planner: one PushCube episode planned" in r.stdout
    assert "FAIL" not in r.stdout


def test_doctor_fails_with_the_fix_when_the_renderer_cannot_start():
    env = dict(os.environ, VK_ICD_FILENAMES="/nonexistent-icd.json", BAGBC_PROGRESS="0")
    r = subprocess.run([sys.executable, "-m", "bagbc.cli", "doctor", "--no-planner"], capture_output=True, text=True,
                       timeout=300, env=env)
    assert r.returncode == 2, r.stdout + r.stderr
    line = next(l for l in r.stdout.splitlines() if l.startswith("FAIL"))
    assert "renderer" in line and "install a Vulkan driver" in line
    assert "bagbc: error: doctor: render failed" in r.stderr and "Traceback" not in r.stderr
