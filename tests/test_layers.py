"""The package's layers point down only, and no modules import each other in a circle.

Read from the installed package's source files (every ``import``, also those
inside functions), so a lower layer that reaches up fails here.
"""

import ast
import functools
import importlib.util
import os

import pytest

import rcq  # noqa: F401  (the installed package: rcq.plugins is importable)

# Lowest first. A module may import from its own layer and the layers below.
LAYERS = [
    ("rcq.errors", "rcq.backend"),
    ("rcq.optics", "rcq.io", "rcq.scenes"),
    ("rcq.options",),
    ("rcq.volume",),
    ("rcq.march",),
    ("rcq.renderer",),
    ("rcq.plugins",),
    ("rcq.analysis", "rcq.scan"),
    ("rcq.cli", "rcq.__main__"),
]


def _layer(module: str) -> int | None:
    for i, prefixes in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return i
    return None


def _modules():
    """(module name, file) of every module of the installed package except the façade ``rcq/__init__``."""
    out = []
    subpackages = ("plugins", "scenes")  # installed inside rcq/, kept in their own top-level folders
    for pkg in ("rcq",) + tuple(f"rcq.{s}" for s in subpackages):
        spec = importlib.util.find_spec(pkg)
        if spec is None:
            continue
        for base in spec.submodule_search_locations:
            for folder, dirs, files in os.walk(base):
                if pkg == "rcq" and folder == base:
                    dirs[:] = [d for d in dirs if d not in subpackages]
                rel = os.path.relpath(folder, base)
                for f in files:
                    if not f.endswith(".py"):
                        continue
                    parts = [pkg] + ([] if rel == "." else rel.split(os.sep)) + [f[:-3]]
                    if parts[-1] == "__init__":
                        parts = parts[:-1]
                    name = ".".join(parts)
                    if name != "rcq":
                        out.append((name, os.path.join(folder, f)))
    return out


@functools.lru_cache(maxsize=None)
def _tree(path: str) -> ast.Module:
    """A file's syntax tree, parsed once a process (session 35: the 79 modules' parse took about 2 s under load, in
    test_imports_point_down's cases and again in test_no_import_cycles and test_optics_imports_no_ray_machinery;
    the trees are only read)."""
    with open(path, encoding="utf-8") as fh:
        return ast.parse(fh.read())


def _imports(name: str, path: str, top_level_only: bool = False):
    tree = _tree(path)
    pkg = name if path.endswith("__init__.py") else name.rsplit(".", 1)[0]
    nodes = tree.body if top_level_only else ast.walk(tree)
    for node in nodes:
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            yield mod
            for a in node.names:  # "from rcq.march import skip" imports rcq.march.skip
                yield f"{mod}.{a.name}"


MODULES = _modules()


def test_every_module_has_a_layer():
    assert len(MODULES) > 30
    missing = [m for m, _ in MODULES if _layer(m) is None]
    assert not missing, f"modules outside LAYERS: {missing}"


@pytest.mark.parametrize("name, path", MODULES, ids=[m for m, _ in MODULES])
def test_imports_point_down(name, path):
    mine = _layer(name)
    up = sorted({m for m in _imports(name, path) if m.startswith("rcq") and m != "rcq"
                 and (_layer(m) or 0) > mine})
    assert not up, f"{name} (layer {mine}) imports from higher layers: {up}"


def test_optics_imports_no_ray_machinery():
    # The numerics of one sample and one ray know nothing of grids, marches or renderers.
    for name, path in MODULES:
        if name.startswith("rcq.optics"):
            bad = [m for m in _imports(name, path) if m.startswith(("rcq.volume", "rcq.march", "rcq.renderer",
                                                                     "rcq.analysis", "rcq.options"))]
            assert not bad, f"{name} imports {bad}"


def test_no_import_cycles():
    known = {m for m, _ in MODULES}
    graph = {m: {i for i in _imports(m, p, top_level_only=True) if i in known and i != m} for m, p in MODULES}
    state = {}

    def visit(m, stack):
        state[m] = "open"
        for n in graph[m]:
            if state.get(n) == "open":
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(n):] + [n]))
            if n not in state:
                visit(n, stack + [n])
        state[m] = "done"

    for m in graph:
        if m not in state:
            visit(m, [m])


def test_the_check_can_fail(tmp_path):
    # A lower layer importing a higher one is caught (the test is not vacuous).
    bad = tmp_path / "bad.py"
    bad.write_text("from rcq.march.march import march\n", encoding="utf-8")
    assert [m for m in _imports("rcq.optics.bad", str(bad)) if (_layer(m) or 0) > _layer("rcq.optics.bad")]
