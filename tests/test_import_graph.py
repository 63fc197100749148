"""No import cycles between the project's modules (``envs`` and ``sb3_d3ql``).

The graph is read from the source with :mod:`ast`, not from ``sys.modules``: every import
statement counts wherever it is (module level, inside a function, under ``TYPE_CHECKING``,
in a ``try``), as does ``importlib.import_module("literal")``. An edge goes to the module
named: ``import a.b`` and ``from a.b import c`` point at ``a.b``, or at ``a.b.c`` when ``c``
is a submodule. The parent packages that Python also initialises are not edges (otherwise
every ``__init__`` re-exporting its submodules would be a cycle with each of them).
"""

from __future__ import annotations

import ast
import itertools
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("envs", "sb3_d3ql")


def module_files(root: pathlib.Path, packages: tuple[str, ...]) -> dict[str, pathlib.Path]:
    """``{dotted module name: file}`` for every ``.py`` file under ``root/<package>``."""
    modules = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join(parts)] = path
    return modules


def _resolve(name: str, modules: dict[str, pathlib.Path]) -> str | None:
    """``name`` if it is a project module, else its longest prefix that is one (or None)."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in modules:
            return candidate
        parts.pop()
    return None


def _imports(tree: ast.AST, module: str, is_package: bool, modules: dict) -> dict[str, int]:
    """``{imported project module: line of the first such import}`` of one module's ``tree``."""
    package = module if is_package else module.rpartition(".")[0]
    found: list[tuple[str | None, int]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(_resolve(alias.name, modules), node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                parts = parts[: len(parts) - (node.level - 1)]
                base = ".".join([*parts, *([node.module] if node.module else [])])
            else:
                base = node.module or ""
            for alias in node.names:
                # ``from x import y``: an edge to x.y if it is a submodule, else to x.
                sub = f"{base}.{alias.name}"
                found.append((sub if sub in modules else _resolve(base, modules), node.lineno))
        elif (
            isinstance(node, ast.Call)
            and (
                (isinstance(node.func, ast.Attribute) and node.func.attr == "import_module")
                or (isinstance(node.func, ast.Name) and node.func.id == "import_module")
            )
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            found.append((_resolve(node.args[0].value, modules), node.lineno))
    edges: dict[str, int] = {}
    for target, line in sorted(found, key=lambda item: item[1]):
        # A module naming itself is no cycle with another module.
        if target is not None and target != module:
            edges.setdefault(target, line)
    return edges


def import_graph(
    root: pathlib.Path = ROOT, packages: tuple[str, ...] = PACKAGES
) -> dict[str, dict[str, int]]:
    """``{module: {imported project module: line of the first such import}}``."""
    modules = module_files(root, packages)
    graph = {}
    for module, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        graph[module] = _imports(tree, module, path.name == "__init__.py", modules)
    return graph


def _reachable(graph: dict[str, dict[str, int]], start: str) -> set[str]:
    seen, todo = {start}, [start]
    while todo:
        for nxt in graph.get(todo.pop(), {}):
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


def find_cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """One shortest cycle ``[m0, m1, ..., m0]`` per group of mutually importing modules
    (strongly connected component), through the group's first module by name."""
    reach = {m: _reachable(graph, m) for m in graph}
    cycles, done = [], set()
    for start in sorted(graph):
        group = {m for m in reach[start] if start in reach[m]} - {start}
        if start in done or not group:
            continue
        done |= group | {start}
        # Breadth-first search from start back to start inside the group.
        parents: dict[str, str] = {}
        frontier, end = [start], None
        while frontier and end is None:
            following = []
            for node in frontier:
                for nxt in sorted(graph[node]):
                    if nxt == start:
                        end = node
                        break
                    if nxt in group and nxt not in parents:
                        parents[nxt] = node
                        following.append(nxt)
                if end is not None:
                    break
            frontier = following
        path = [start]
        node = end
        while node != start:
            path.insert(1, node)
            node = parents[node]
        cycles.append([*path, start])
    return cycles


def find_cycle(graph: dict[str, dict[str, int]]) -> list[str] | None:
    """The first cycle of :func:`find_cycles`, or ``None``."""
    cycles = find_cycles(graph)
    return cycles[0] if cycles else None


def describe(cycles: list[list[str]], graph: dict[str, dict[str, int]]) -> str:
    modules = module_files(ROOT, PACKAGES)
    lines = [f"{len(cycles)} import cycle(s):"]
    for cycle in cycles:
        lines.append(" -> ".join(cycle))
        for a, b in itertools.pairwise(cycle):
            where = modules.get(a)
            location = f"{where.relative_to(ROOT)}:{graph[a][b]}" if where else "?"
            lines.append(f"    {a} imports {b}  ({location})")
    return "\n".join(lines)


def test_no_import_cycles():
    graph = import_graph()
    cycles = find_cycles(graph)
    if cycles:
        print(describe(cycles, graph))
    assert not cycles, describe(cycles, graph)


def test_the_graph_sees_the_projects_imports():
    graph = import_graph()
    assert {"envs", "envs.config", "sb3_d3ql", "sb3_d3ql.transfer.selection"} <= set(graph)
    assert "envs.config" in graph["envs.uav_env"]
    assert "envs.config" in graph["envs"]  # from envs.config import ... in the package
    # ``from sb3_d3ql.transfer import X`` is an edge to the package, not to a submodule.
    assert "sb3_d3ql.transfer" in graph["sb3_d3ql"]


def _write(root: pathlib.Path, files: dict[str, str]) -> None:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_function_level_and_type_checking_imports_make_cycles(tmp_path):
    _write(
        tmp_path,
        {
            "pkg/__init__.py": "from pkg.a import A\n",
            "pkg/a.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
            "    from pkg.b import B\nA = 1\n",
            "pkg/b.py": "def f():\n    from pkg import c\n",
            "pkg/c.py": "import os\n\ndef g():\n    from . import a\n",
        },
    )
    graph = import_graph(tmp_path, ("pkg",))
    assert graph["pkg"] == {"pkg.a": 1}
    assert graph["pkg.b"] == {"pkg.c": 2}  # a submodule imported from its package
    assert graph["pkg.c"] == {"pkg.a": 4}  # a relative import
    assert find_cycle(graph) == ["pkg.a", "pkg.b", "pkg.c", "pkg.a"]
    _write(tmp_path, {"pkg/c.py": "import importlib\nimportlib.import_module('pkg.b')\n"})
    assert find_cycle(import_graph(tmp_path, ("pkg",))) == ["pkg.b", "pkg.c", "pkg.b"]
    _write(tmp_path, {"pkg/b.py": "import os\n", "pkg/c.py": "from pkg.a import A\nimport pkg.a\n"})
    graph = import_graph(tmp_path, ("pkg",))
    assert graph["pkg.c"] == {"pkg.a": 1}  # A is a name of pkg.a, not a submodule
    assert find_cycle(graph) is None


#: The subpackages of ``sb3_d3ql`` (the root's own modules, ``cli`` and ``semi_mdp``, belong to
#: the package ``sb3_d3ql``).
def package_of(module: str) -> str:
    """The package a module belongs to: ``envs``, ``sb3_d3ql`` or ``sb3_d3ql.<subpackage>``."""
    parts = module.split(".")
    if parts[0] == "envs":
        return "envs"
    if len(parts) > 1 and (ROOT / "sb3_d3ql" / parts[1]).is_dir():
        return f"sb3_d3ql.{parts[1]}"
    return "sb3_d3ql"


def package_graph(graph: dict[str, dict[str, int]]) -> dict[str, dict[str, int]]:
    """The import graph between packages (``{package: {imported package: 1}}``), each edge
    standing for at least one module of one importing a module of the other."""
    packages: dict[str, dict[str, int]] = {}
    for module, imports in graph.items():
        edges = packages.setdefault(package_of(module), {})
        for target in imports:
            if package_of(target) != package_of(module):
                edges[package_of(target)] = 1
    return packages


def test_no_package_imports_one_that_imports_it_back():
    graph = package_graph(import_graph())
    assert {"envs", "sb3_d3ql.common", "sb3_d3ql.transfer", "sb3_d3ql.zoo"} <= set(graph)
    cycles = find_cycles(graph)
    assert not cycles, f"package-level import cycles: {cycles}"


def test_common_and_envs_import_no_other_project_package():
    """``sb3_d3ql.common`` works on any discrete-action env (no UAV domain, no transfer, no
    experiments); ``envs`` is the UAV domain and imports nothing of ``sb3_d3ql``."""
    graph = package_graph(import_graph())
    assert set(graph["sb3_d3ql.common"]) == set()
    assert set(graph["envs"]) == set()


def test_package_cycles_are_seen(tmp_path):
    _write(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/a/__init__.py": "",
            "pkg/a/x.py": "from pkg.b import y\n",
            "pkg/b/__init__.py": "",
            "pkg/b/y.py": "import os\n\ndef f():\n    from pkg.a import z\n",
            "pkg/a/z.py": "import os\n",
        },
    )
    graph = import_graph(tmp_path, ("pkg",))
    # No module cycle (x -> y -> z), but the packages a and b import each other.
    assert find_cycle(graph) is None
    packages: dict[str, dict[str, int]] = {}
    for module, imports in graph.items():
        mine = ".".join(module.split(".")[:2])
        for target in imports:
            theirs = ".".join(target.split(".")[:2])
            if theirs != mine:
                packages.setdefault(mine, {})[theirs] = 1
    assert find_cycle(packages) == ["pkg.a", "pkg.b", "pkg.a"]
