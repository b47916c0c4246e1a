"""``bagbc doctor``: whether this machine can run bagbc, checked piece by piece in seconds, before a
long command finds out. Each check prints one line; a failed one says how to fix it; the exit
status is non-zero when a required piece fails."""

from __future__ import annotations

import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from bagbc.errors import UserError

#: The versions bagbc is pinned to (pyproject.toml says why).
PINNED = {"mani-skill": "3.0.1"}


@dataclass
class DoctorConfig:
    """Check this machine: Python, pinned packages, the renderer, torch's device, the planner, Ray, disk."""

    render: bool = True
    """Render one frame of a task (a few seconds): the check that catches a missing Vulkan driver."""
    planner: bool = True
    """Plan one PushCube episode with ManiSkill3's motion planner (mplib; segfaults under numpy 2)."""
    disk: Path = Path(".")
    """Where studies will write: its free space is checked."""


def _version(pkg: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(pkg)
    except PackageNotFoundError:
        return None


def check_python() -> tuple[bool, str]:
    ok = (3, 10) <= sys.version_info[:2] < (3, 13)
    return ok, f"Python {sys.version.split()[0]}" + ("" if ok else ": bagbc needs 3.10-3.12 (make a venv with one)")


def check_packages() -> tuple[bool, str]:
    problems = []
    for pkg, want in PINNED.items():
        have = _version(pkg)
        if have != want:
            problems.append(f"{pkg} {have or 'missing'} (pinned {want})")
    numpy = _version("numpy") or "missing"
    if not numpy.startswith("1."):
        problems.append(f"numpy {numpy} (mplib 0.1.1's planner needs numpy < 2)")
    torch = _version("torch")
    if torch is None:
        problems.append("torch missing")
    if problems:
        return False, "packages: " + "; ".join(problems) + ": run `make setup` (or pip install -e .)"
    return True, f"packages: mani-skill {PINNED['mani-skill']}, numpy {numpy}, torch {torch}"


def check_render() -> tuple[bool, str]:
    """One point-cloud frame of PushCube, and the Vulkan device SAPIEN picked."""
    try:
        import sapien

        device = sapien.render.get_device_summary().splitlines()[0].strip()
        if "llvmpipe" in device:
            device += " (Mesa lavapipe: rendering on the CPU)"
    except Exception as e:  # noqa: BLE001 - any failure here is the renderer's
        return False, (f"renderer: SAPIEN found no Vulkan device ({type(e).__name__}: {str(e)[:120]}): install a "
                       "Vulkan driver (CPU: Mesa lavapipe >= 24.3, scripts/system-deps.sh; GPU: the NVIDIA driver's ICD)")
    try:
        from bagbc.envs.make import make_env

        t0 = time.perf_counter()
        env = make_env("PushCube-v1", obs_mode="pointcloud")
        env.reset(seed=0)
        env.step(env.action_space.sample())
        dt = time.perf_counter() - t0
        env.close()
    except Exception as e:  # noqa: BLE001
        return False, (f"renderer: {device}, but a frame failed ({type(e).__name__}: {str(e)[:160]}): check the "
                       "Vulkan driver (VK_ICD_FILENAMES, `vulkaninfo --summary`)")
    return True, f"renderer: {device}; one PushCube point-cloud env made and stepped in {dt:.1f} s"


def check_torch() -> tuple[bool, str]:
    import torch

    if torch.cuda.is_available():
        return True, f"torch {torch.__version__}: CUDA on {torch.cuda.get_device_name(0)}"
    return True, f"torch {torch.__version__}: CPU ({torch.get_num_threads()} threads); no CUDA device"


def check_planner() -> tuple[bool, str]:
    try:
        import contextlib
        import io

        from bagbc.envs.make import make_env
        from bagbc.tasks import get_task

        task = get_task("PushCube-v1")
        env = make_env("PushCube-v1", obs_mode="none", control_mode=task.expert_control_mode)
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            res = task.expert(env, seed=0)
        dt = time.perf_counter() - t0
        env.close()
    except Exception as e:  # noqa: BLE001
        return False, (f"planner: failed ({type(e).__name__}: {str(e)[:160]}): mplib needs numpy < 2 "
                       "(pip install 'numpy<2')")
    ok = res != -1
    return ok, f"planner: one PushCube episode planned in {dt:.1f} s" + ("" if ok else " but it failed")


def check_ray() -> tuple[bool, str]:
    have = _version("ray")
    return True, f"Ray {have} installed (--ray local)" if have else "Ray: not installed (optional: pip install bagbc[ray])"


def check_disk(path: Path) -> tuple[bool, str]:
    free = shutil.disk_usage(Path(path).resolve() if Path(path).exists() else Path(".").resolve()).free / 2**30
    note = "" if free >= 10 else ": a study needs several GB (demonstrations, datasets, runs)"
    return True, f"disk: {free:.0f} GB free at {Path(path).resolve()}{note}"


def doctor(cfg: DoctorConfig) -> int:
    checks = [("python", check_python, True), ("packages", check_packages, True), ("torch", check_torch, True)]
    if cfg.render:
        checks.append(("render", check_render, True))
    if cfg.planner:
        checks.append(("planner", check_planner, True))
    checks += [("ray", check_ray, False), ("disk", lambda: check_disk(cfg.disk), False)]
    failed = []
    for name, fn, required in checks:
        ok, line = fn()
        print(f"{'ok  ' if ok else 'FAIL'} {line}", flush=True)
        if not ok and required:
            failed.append(name)
    if failed:
        raise UserError(f"doctor: {', '.join(failed)} failed (the lines above say how to fix each)")
    print("doctor: all required checks passed")
    return 0


COMMANDS = {"doctor": (DoctorConfig, doctor)}
