"""The import graph of the repository: layers ``kernels`` (imported as ``mdjax_kernels``) ←
``mdjax`` ← ``perception`` ← ``experiments``; no module imports a layer above its own, none loads code
by file path, and the module graph (every import, lazy ones inside functions included) has no circle
outside a package's own ``__init__``.

The graph is read from the source (``ast``), not from ``sys.modules``: a lazy import inside a
function is an edge too, and so is ``importlib.import_module("<literal>")``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: folder -> (import name, layer); a module may import its own layer and those below.
LAYERS = {"kernels": ("mdjax_kernels", 0), "mdjax": ("mdjax", 1), "perception": ("perception", 2),
          "experiments": ("experiments", 3)}
TOP = {name: layer for name, layer in LAYERS.values()}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    parts[0] = LAYERS[parts[0]][0]
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    out = {}
    for folder in LAYERS:
        for p in sorted((ROOT / folder).rglob("*.py")):
            if "__pycache__" not in p.parts:
                out[_module_name(p)] = p
    return out


def _imports(path: Path, name: str, root: Path = ROOT) -> tuple[set[str], list[str]]:
    """Imported module names (absolute) and by-path loading sites of one file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found, by_path = set(), []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            found.add(mod)
            found |= {f"{mod}.{a.name}" for a in node.names}        # `from pkg import submodule`
        elif isinstance(node, ast.Call):
            f = node.func
            fname = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
            if fname in ("import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant):
                found.add(str(node.args[0].value))
            if fname in ("spec_from_file_location", "SourceFileLoader", "run_path", "load_source"):
                by_path.append(f"{path.relative_to(root)}:{node.lineno} {fname}")
    return found, by_path


@pytest.fixture(scope="module")
def graph():
    mods = _modules()
    edges, by_path = {}, []
    for name, path in mods.items():
        imps, bp = _imports(path, name)
        by_path += bp
        edges[name] = {m for m in imps if m in mods}
    return mods, edges, by_path


def _layer(mod: str) -> int | None:
    return TOP.get(mod.split(".")[0])


def test_no_upward_import(graph):
    mods, _, _ = graph
    bad = []
    for name, path in mods.items():
        imps, _ = _imports(path, name)
        for m in imps:
            lm = _layer(m)
            if lm is not None and lm > _layer(name):
                bad.append(f"{name} imports {m}")
    assert not bad, "imports of a higher layer (kernels <- mdjax <- perception <- experiments):\n" + "\n".join(bad)


def test_no_module_of_a_higher_layer_named_in_a_string(graph):
    """A dotted module name of a higher layer written as a string (a list fed to ``import_module``)
    is an upward import too; plug-ins above a layer are announced by entry points instead."""
    mods, _, _ = graph
    bad = []
    for name, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if (isinstance(node, ast.Constant) and isinstance(node.value, str) and "." in node.value
                    and node.value in mods and _layer(node.value) > _layer(name)):
                bad.append(f"{name}:{node.lineno} names {node.value!r}")
    assert not bad, "\n".join(bad)


#: Files allowed to load code by path, and why: only a user's own file named on the command line,
#: never a module of this repository.
BY_PATH_ALLOWED = {"mdjax/plugins.py": "eval gen --plugin FILE.py executes the user's metric file"}


def test_no_loading_by_path(graph):
    _, _, by_path = graph
    bad = [b for b in by_path if b.split(":")[0] not in BY_PATH_ALLOWED]
    assert not bad, "code loaded by file path:\n" + "\n".join(bad)


def test_no_import_circle(graph):
    """Tarjan's strongly connected components over module edges; a package's ``__init__`` importing
    its own submodules (and those importing the package) is the facade, not a circle."""
    _, edges, _ = graph

    def real(a, b):
        return not (b == a.rpartition(".")[0] or a == b.rpartition(".")[0] or a == b)

    index, low, stack, on, comps = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(x for x in edges[v] if real(v, x)):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    assert not comps, "import circles:\n" + "\n".join(" <-> ".join(c) for c in comps)


def test_the_checker_sees_lazy_upward_and_by_path_imports(tmp_path):
    """The reader itself, on a planted file: a lazy import inside a function, a relative import, an
    importlib literal and a by-path load are all found, and the layer rule flags the upward ones."""
    src = ("def f():\n    from perception.chain import lift_samples\n"
           "import importlib\nimportlib.import_module('experiments.x')\n"
           "from .sources import SOURCES\n"
           "import importlib.util as u\nu.spec_from_file_location('x', 'y.py')\n")
    q = tmp_path / "probe.py"
    q.write_text(src)
    imps, by_path = _imports(q, "mdjax.probe", root=tmp_path)
    assert {"perception.chain", "experiments.x", "mdjax.sources"} <= imps
    assert [m for m in imps if (_layer(m) or 0) > _layer("mdjax.probe")] != []
    assert by_path == ["probe.py:7 spec_from_file_location"]
