"""bagbc's modules import each other without a cycle (function-local imports included), and no
module imports another's underscore names."""

import ast
from pathlib import Path

import bagbc

ROOT = Path(bagbc.__file__).resolve().parent


def _modules() -> dict[str, Path]:
    out = {}
    for path in ROOT.rglob("*.py"):
        parts = ("bagbc",) + path.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imports(name: str, path: Path, known: set[str]):
    """(imported bagbc module, imported names) for every import statement, wherever it sits."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("bagbc"):
                    yield a.name, []
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            if not base.startswith("bagbc"):
                continue
            for a in node.names:
                sub = f"{base}.{a.name}"
                if sub in known:  # from bagbc.envs import open_cabinet: the submodule
                    yield sub, []
                else:
                    yield base, [a.name]


def _graph():
    mods = _modules()
    known = set(mods)
    graph, private = {}, []
    for name, path in mods.items():
        deps = set()
        for target, names in _imports(name, path, known):
            if target in known and target != name:
                deps.add(target)
            private += [f"{name} imports {target}.{n}" for n in names
                        if n.startswith("_") and not n.startswith("__") and target != name]
        graph[name] = deps
    return graph, private


def test_no_import_cycle():
    graph, _ = _graph()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycle = stack[stack.index(d):] + [d]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_no_module_imports_underscore_names():
    _, private = _graph()
    assert not private, "\n".join(private)


def test_the_walk_sees_local_imports():
    graph, _ = _graph()
    assert "bagbc.scale.ray_train" in graph["bagbc.commands"]  # imported inside train()
    assert "bagbc.registry" in graph["bagbc.envs.open_cabinet"]


#: bagbc's layers, lowest first (the README's layout): a module imports only from its own layer or
#: below. The commands that choose a backend (Ray) sit above ``scale`` and pass it down, so nothing
#: below them imports ``scale``.
LAYERS = [
    {"errors", "files", "streams", "safety", "lock", "progress", "logs", "given", "device", "stats"},
    {"sim"},
    {"registry", "envs", "tasks"},
    {"collect", "convert", "data"},
    {"model"},
    {"policy"},
    {"evaluate"},
    {"train"},
    {"stages"},
    {"report"},
    {"scale"},
    {"experiments", "demo", "doctor"},
    {"commands", "cli"},
]


def _layer(module: str) -> int:
    parts = module.split(".")
    top = parts[1] if len(parts) > 1 else "cli"
    found = [i for i, layer in enumerate(LAYERS) if top in layer]
    assert found, f"{module} belongs to no declared layer: add its package to LAYERS"
    return found[0]


def test_imports_run_only_down_the_layers():
    mods = _modules()
    up = []
    for name, path in sorted(mods.items()):
        for dep, _ in _imports(name, path, set(mods)):
            if dep != "bagbc" and _layer(dep) > _layer(name):
                up.append(f"{name} -> {dep}")
    assert not up, "imports that run back up the layers: " + "; ".join(up)
