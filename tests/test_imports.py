"""The import graph of ``effgrasp/`` (module-level and function-level imports alike) has no cycle, and no
module takes another's private names (``from effgrasp.x import _name``, ``x._name``)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "effgrasp"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """``{module: {effgrasp modules it imports anywhere in its body}}``; ``from a import b`` counts as an
    import of ``a.b`` when that is a module, else of ``a``."""
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        edges: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative import
                    base = name.split(".")[: len(name.split(".")) - node.level + (1 if is_package else 0)]
                    module = ".".join(base + ([node.module] if node.module else []))
                else:
                    module = node.module or ""
                targets = [f"{module}.{alias.name}" for alias in node.names] + [module]
            for target in targets:
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target and target != name and target.startswith("effgrasp"):
                    edges.add(target)
                    break  # `from a import b`: the most specific module only
        graph[name] = edges
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of modules (first == last), or None."""
    state: dict[str, int] = {}  # 1 = on the stack, 2 = done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_graph_is_built_from_the_sources() -> None:
    graph = import_graph()
    assert "effgrasp.representation" in graph["effgrasp.module"]
    assert "effgrasp.runs" in graph["effgrasp.eval"]
    assert "effgrasp.train" not in graph["effgrasp.eval"]


def test_find_cycle_detects_a_cycle() -> None:
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle() -> None:
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def is_private(name: str) -> bool:
    """A module-private name: one leading underscore (``_check``), not a dunder (``__version__``)."""
    return name.startswith("_") and not name.startswith("__")


def private_imports(source: str, module: str) -> list[str]:
    """``"line: name"`` for each private name that ``source`` (the text of effgrasp ``module``) takes from
    another effgrasp module: ``from effgrasp.x import _name``, or ``alias._name`` on a module it imported
    (``import effgrasp.x as alias``, ``from effgrasp import x``)."""
    found: list[str] = []
    modules: set[str] = set()  # local names bound to effgrasp modules
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against the importing module's package
                package = module.split(".")[: len(module.split(".")) - node.level]
                base = ".".join(package + ([node.module] if node.module else []))
            if base.split(".")[0] != "effgrasp" or base == module:
                continue
            for alias in node.names:
                if is_private(alias.name):
                    found.append(f"{node.lineno}: from {base} import {alias.name}")
                elif (PACKAGE.parent / Path(*f"{base}.{alias.name}".split("."))).with_suffix(".py").is_file():
                    modules.add(alias.asname or alias.name)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "effgrasp" and alias.name != module:
                    modules.add(alias.asname or alias.name)
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and is_private(node.attr):
            owner = ast.unparse(node.value)
            if owner in modules:
                found.append(f"{node.lineno}: {owner}.{node.attr}")
    return found


def test_the_private_import_check_sees_both_forms() -> None:
    source = ("from effgrasp.checks import _check, check_run_dir\nimport effgrasp.data.files as files\n"
              "from effgrasp.data import cache\nfrom effgrasp.errors import __doc__\n"
              "files._imread(1)\ncache._key()\nself._private\n")
    assert private_imports(source, "effgrasp.predict") == [
        "1: from effgrasp.checks import _check", "5: files._imread", "6: cache._key"]
    assert private_imports("from ._x import y\nfrom . import _z\n", "effgrasp.data.base") == [
        "2: from effgrasp.data import _z"]


def test_no_private_name_is_imported_across_modules() -> None:
    offences = []
    for path in sorted(PACKAGE.rglob("*.py")):
        offences += [f"{path.relative_to(PACKAGE.parent)}:{hit}"
                     for hit in private_imports(path.read_text(), _module_name(path))]
    assert not offences, ("private names used outside their module (make them public, or move the code "
                          "that needs them): " + "; ".join(offences))
