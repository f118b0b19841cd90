"""No import cycles inside ``votabench`` (issues 12.5 and 20), checked on the source with the stdlib alone.

The graph has one node per module of the package (found by walking its files; nothing is imported) and
an edge for every import statement naming another module of the package, wherever it is written: at
module level, in class bodies, in function bodies and in ``if TYPE_CHECKING:`` blocks. Function-level
imports count because that is where cycles hide: a call made at import time runs them (``import
votabench`` registering the envs, a prompt module building examples with the expert), and a cycle that
only shows at runtime is still a cycle. Annotation-only imports count too, so that turning one into a
runtime import can never close a loop. Left out are dynamic imports of a string
(``importlib.import_module``: the registries and the CLI's command list), which no source reader sees.

Edges: ``from pkg import name`` is an edge to ``pkg`` (it runs ``pkg/__init__`` first) and, when
``pkg.name`` is a module, to that module too; ``import a.b.c`` is an edge to ``a.b.c`` alone (the parent
packages it initialises are not edges, or every package ``__init__`` re-exporting a submodule would be
a cycle). This is the graph of the project's shared ``cycles.py`` check; import-linter's (grimp) is a
subgraph of it.

``python tests/test_import_graph.py [--module-level] [--runtime]`` prints the cycles (strongly connected
components) of the graph, of its module-level imports only, or without ``TYPE_CHECKING`` blocks.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def module_files(root: Path, package: str) -> dict[str, tuple[Path, bool]]:
    """Module name -> (file, is a package ``__init__``) for every ``.py`` file of ``package`` under root."""
    out: dict[str, tuple[Path, bool]] = {}
    for path in sorted((root / package).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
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


def import_graph(
    root: Path, package: str, function_level: bool = True, type_checking: bool = True
) -> dict[str, set[str]]:
    """Module -> the package's modules it imports (see the module docstring for what counts)."""
    modules = module_files(root, package)
    graph: dict[str, set[str]] = {}
    for name, (path, is_pkg) in modules.items():
        here = name.split(".") if is_pkg else name.split(".")[:-1]  # the package relative imports start at
        targets: set[str] = set()
        tree = ast.parse(path.read_text(), str(path))
        for node in _imports(tree.body, function_level, type_checking):
            if isinstance(node, ast.Import):
                targets.update(a.name for a in node.names if a.name in modules)
                continue
            if node.level:
                base = here[: len(here) - node.level + 1]
                source = ".".join([*base, node.module] if node.module else base)
            else:
                source = node.module or ""
            if source in modules:
                targets.add(source)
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


def test_votabench_has_no_import_cycles() -> None:
    graph = import_graph(ROOT, "votabench")
    assert "votabench.world.state" in graph and "votabench.cli.main" in graph  # the walk found the package
    # Every kind of import is in it: an annotation-only one and a function-level one.
    assert "votabench.data.models" in graph["votabench.world.layout"]
    assert "votabench.data" in graph["votabench.policies.prompts"]
    found = cycles(graph)
    assert not found, "import cycles:\n" + "\n\n".join(_explain(graph, c) for c in found)


def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_the_graph_sees_every_kind_of_import(tmp_path: Path) -> None:
    # The checker itself: a cycle through a function-level import, through a package's __init__, a
    # relative one, and one that only a TYPE_CHECKING block closes.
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
        },
    )
    graph = import_graph(tmp_path, "pkg")
    assert graph["pkg"] == {"pkg.a"}
    assert graph["pkg.a"] == {"pkg", "pkg.b"}  # `from pkg import b`: the module, and pkg's __init__ first
    assert graph["pkg.b"] == {"pkg.a"}  # counted although it is inside a function
    assert graph["pkg.c"] == {"pkg.d"}  # counted although only a type checker reads it
    assert graph["pkg.d"] == {"pkg.c"}  # `import pkg.c`: that module alone
    assert graph["pkg.sub.e"] == {"pkg.sub", "pkg.sub.f"} and graph["pkg.sub.f"] == {"pkg.sub.e"}
    assert graph["pkg.v"] == {"pkg"}  # a name of the package root: an edge to the root
    triangle, pair, sub = ["pkg", "pkg.a", "pkg.b"], ["pkg.c", "pkg.d"], ["pkg.sub.e", "pkg.sub.f"]
    assert cycles(graph) == [triangle, pair, sub]
    module_level = import_graph(tmp_path, "pkg", function_level=False)
    assert module_level["pkg.b"] == set() and cycles(module_level) == [["pkg", "pkg.a"], pair, sub]
    runtime = import_graph(tmp_path, "pkg", type_checking=False)
    assert runtime["pkg.c"] == set() and cycles(runtime) == [triangle, sub]


if __name__ == "__main__":
    flags = sys.argv[1:]
    g = import_graph(
        ROOT,
        "votabench",
        function_level="--module-level" not in flags,
        type_checking="--runtime" not in flags,
    )
    n_edges = sum(map(len, g.values()))
    found = cycles(g)
    print(f"{len(g)} modules, {n_edges} edges, {len(found)} cycle(s)")
    for c in found:
        print(f"{len(c)} modules:\n{_explain(g, c)}")
