"""bagbc as a package: every third-party module it imports is declared in pyproject, and a
`pip install .` (not the editable checkout) holds every module and its data, each importable."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: import name -> distribution name, where they differ
DIST = {"yaml": "pyyaml", "cv2": "opencv-python", "mani_skill": "mani-skill", "fpsample": "fpsample",
        "safetensors": "safetensors", "rliable": "rliable", "wandb": "wandb", "ray": "ray",
        "fast_simplification": "fast-simplification", "PIL": "pillow"}


def _declared() -> set[str]:
    import tomllib

    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = list(meta["dependencies"]) + [r for extra in meta["optional-dependencies"].values() for r in extra]
    names = set()
    for r in reqs:
        name = r.split(";")[0]
        for sep in "<>=!~[ ":
            name = name.split(sep)[0]
        names.add(name.strip().lower())
    return names


def _imported() -> set[str]:
    out = set()
    for path in (ROOT / "src" / "bagbc").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                out.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                out.add(node.module.split(".")[0])
    return {m for m in out if m != "bagbc" and m not in sys.stdlib_module_names}


def test_every_imported_package_is_declared():
    declared = _declared()
    missing = sorted(m for m in _imported() if DIST.get(m, m).lower().replace("_", "-") not in declared)
    assert not missing, f"imported by bagbc but not declared in pyproject.toml: {missing}"


def test_a_pip_install_holds_every_module_and_imports_it(tmp_path):
    """The package built and installed by pip (into a folder of its own, the dependencies this
    environment's), not the checkout's source tree."""
    import os

    import shutil

    src = tmp_path / "src-copy"  # the build writes build/ beside the sources: a copy, not the checkout
    shutil.copytree(ROOT / "src", src / "src", ignore=shutil.ignore_patterns("*.egg-info", "__pycache__"))
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    target = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(src)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    code = ("import importlib, pathlib, pkgutil, sys, bagbc\n"
            "root = pathlib.Path(bagbc.__file__).parent\n"
            f"assert root == pathlib.Path({str(target / 'bagbc')!r}), root\n"
            "names = [m.name for m in pkgutil.walk_packages([str(root)], 'bagbc.')]\n"
            "[importlib.import_module(n) for n in names]\n"
            "assert list((root / 'scale' / 'grids').glob('*.yaml'))\n"
            "print(len(names))")
    env = dict(os.environ, PYTHONPATH=str(target))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert int(r.stdout.strip()) >= 60
