"""No import cycles in the core or the plugins (issues 12.5, 20.3), checked on the source with the stdlib.

The graph has one node per module of ``votabench`` and of every plugin package (found by walking their
files; nothing is imported) and an edge for every import statement naming another of those modules,
wherever it is written: at module level, in class and function bodies, and under ``if TYPE_CHECKING:``.
Function-level imports count because that is where cycles hide: a call made at import time runs them
(``import votabench`` registering the envs, a prompt built at import), and a cycle that only shows at
runtime is still a cycle. ``TYPE_CHECKING`` imports count so that the wings' order (ARCHITECTURE.md) is
also the order of the types they name. Left out are dynamic imports of a string
(``importlib.import_module``: the registries and the CLI's command list), which no source reader sees.

Edges: ``from pkg import name`` is an edge to ``pkg`` (its ``__init__`` runs first, and may import the
importer back: ``votabench.data`` importing ``data.load`` importing ``from votabench.data import paths``)
and to ``pkg.name`` when that is a module; ``import a.b.c`` is an edge to ``a.b.c`` alone (the parents it
initialises are not edges, or every package ``__init__`` re-exporting a submodule would be a cycle).
This is at least as strict as ``../shared/tools/cycles.py``, and the plugins are in the same graph, so a
cycle between two plugins, or through the core, shows too.

``python tests/test_import_graph.py [--runtime] [--module-level]`` prints the cycles (strongly connected
components); ``--runtime`` leaves ``TYPE_CHECKING`` blocks out, ``--module-level`` function bodies.
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PLUGINS = ("votabench_openai", "votabench_hf", "votabench_treesearch", "votabench_d2po", "votabench_thor")
# Where each package's directory lives: the core at the root, the plugins under plugins/.
SOURCES = ((ROOT, "votabench"), *((ROOT / "plugins", p) for p in PLUGINS))


def module_files(base: Path, package: str) -> dict[str, tuple[Path, bool]]:
    """Module name -> (file, is a package ``__init__``) for every ``.py`` file of ``package`` under base."""
    out: dict[str, tuple[Path, bool]] = {}
    for path in sorted((base / package).rglob("*.py")):
        parts = list(path.relative_to(base).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        out[".".join(parts[:-1] if is_pkg else parts)] = (path, is_pkg)
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(
    body: list[ast.stmt], function_level: bool, type_checking: bool
) -> list[ast.Import | ast.ImportFrom]:
    out: list[ast.Import | ast.ImportFrom] = []
    for node in body:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            out.append(node)
            continue
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and not function_level:
            continue
        if isinstance(node, ast.If) and _is_type_checking(node.test) and not type_checking:
            out.extend(_imports(node.orelse, function_level, type_checking))
            continue
        # Any other compound statement: its nested blocks (if/try/with/for/while/match, class and
        # function bodies, except handlers).
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.stmt):
                out.extend(_imports([child], function_level, type_checking))
            elif isinstance(child, (ast.ExceptHandler, ast.match_case)):
                out.extend(_imports(child.body, function_level, type_checking))
    return out


def _nearest(name: str, modules: dict[str, tuple[Path, bool]]) -> str | None:
    """``name`` or its nearest enclosing module of the graph (``import a.b.c`` where only ``a.b`` is ours)."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def import_graph(
    sources: Iterable[tuple[Path, str]] = SOURCES, function_level: bool = True, type_checking: bool = True
) -> dict[str, set[str]]:
    """Module -> the graph's modules it imports (see the module docstring for what counts)."""
    modules: dict[str, tuple[Path, bool]] = {}
    for base, package in sources:
        modules.update(module_files(base, package))
    graph: dict[str, set[str]] = {}
    for name, (path, is_pkg) in modules.items():
        here = name.split(".") if is_pkg else name.split(".")[:-1]  # the package relative imports start at
        targets: set[str] = set()
        for node in _imports(ast.parse(path.read_text(), str(path)).body, function_level, type_checking):
            if isinstance(node, ast.Import):
                targets.update(t for a in node.names if (t := _nearest(a.name, modules)))
                continue
            if node.level:
                base = here[: len(here) - node.level + 1]
                source = ".".join([*base, node.module] if node.module else base)
            else:
                source = node.module or ""
            if nearest := _nearest(source, modules):
                targets.add(nearest)
            targets.update(f"{source}.{a.name}" for a in node.names if f"{source}.{a.name}" in modules)
        targets.discard(name)
        graph[name] = targets
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def _explain(graph: dict[str, set[str]], component: list[str]) -> str:
    members = set(component)
    return "\n".join(f"  {m} -> {', '.join(sorted(graph[m] & members))}" for m in component)


def test_the_core_and_the_plugins_have_no_import_cycles() -> None:
    graph = import_graph()
    # The walk found the core and every plugin.
    assert "votabench.world.state" in graph and "votabench.cli.main" in graph
    assert {m.split(".")[0] for m in graph} == {"votabench", *PLUGINS}
    # Every kind of import is in it: an annotation-only one, a function-level one, one from a plugin.
    assert "votabench.data.models" in graph["votabench.world.layout"]
    assert "votabench.scoring.metrics" in graph["votabench.runner.core"]
    assert "votabench.runs.training_data" in graph["votabench_treesearch.store"]
    found = cycles(graph)
    assert not found, "import cycles:\n" + "\n\n".join(_explain(graph, c) for c in found)


def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_the_graph_sees_every_kind_of_import(tmp_path: Path) -> None:
    # The checker itself: a cycle through a function-level import, a relative one, one through a package
    # __init__ (`from pkg import b` inside pkg, whose __init__ imports pkg.a), a TYPE_CHECKING one, and
    # one between two packages (a plugin and the core).
    _write(
        tmp_path,
        {
            "pkg/__init__.py": "from pkg.a import x\n__version__ = '1'\n",
            "pkg/a.py": "from pkg import b\nx = 1\n",
            "pkg/b.py": "def f():\n    from pkg.a import x\n    return x\n",
            "pkg/c.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg.d import D\n",
            "pkg/d.py": "import pkg.c\nclass D: ...\n",
            "pkg/sub/__init__.py": "",
            "pkg/sub/e.py": "try:\n    from . import f as g\nexcept ImportError:\n    pass\n",
            "pkg/sub/f.py": "class K:\n    from ..sub.e import g\n",
            "pkg/v.py": "from pkg import __version__\n",
            "pkg/w.py": "import pkg.sub.e.nothing\n",
            "plug/__init__.py": "",
            "plug/p.py": "from pkg.v import __version__\n",
            "pkg/q.py": "def f():\n    import plug.p\n",
        },
    )
    sources = [(tmp_path, "pkg"), (tmp_path, "plug")]
    graph = import_graph(sources)
    assert graph["pkg"] == {"pkg.a"}
    assert graph["pkg.a"] == {"pkg", "pkg.b"}  # `from pkg import b`: pkg's __init__ runs first
    assert graph["pkg.b"] == {"pkg.a"}  # counted although it is inside a function
    assert graph["pkg.c"] == {"pkg.d"}  # TYPE_CHECKING imports count
    assert graph["pkg.sub.e"] == {"pkg.sub", "pkg.sub.f"} and graph["pkg.sub.f"] == {"pkg.sub.e"}
    assert graph["pkg.v"] == {"pkg"}  # a name of the package root: an edge to the root
    assert graph["pkg.w"] == {"pkg.sub.e"}  # the nearest module of a dotted import
    assert graph["plug.p"] == {"pkg.v"} and graph["pkg.q"] == {"plug.p"}
    assert cycles(graph) == [["pkg", "pkg.a", "pkg.b"], ["pkg.c", "pkg.d"], ["pkg.sub.e", "pkg.sub.f"]]
    runtime = import_graph(sources, type_checking=False)
    assert runtime["pkg.c"] == set() and ["pkg.c", "pkg.d"] not in cycles(runtime)
    module_level = import_graph(sources, function_level=False)
    assert module_level["pkg.b"] == set() and module_level["pkg.q"] == set()
    assert cycles(module_level) == [["pkg", "pkg.a"], ["pkg.c", "pkg.d"], ["pkg.sub.e", "pkg.sub.f"]]


if __name__ == "__main__":
    args = sys.argv[1:]
    g = import_graph(function_level="--module-level" not in args, type_checking="--runtime" not in args)
    n_edges = sum(map(len, g.values()))
    found = cycles(g)
    print(f"{len(g)} modules, {n_edges} edges, {len(found)} cycle(s)")
    for c in found:
        print(f"{len(c)} modules:\n{_explain(g, c)}")
