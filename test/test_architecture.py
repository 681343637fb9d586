"""The package's structure: layers that import only downwards, no import cycles, command-line
code only in the executables, process-wide settings only in ``g3t_ros.allocator``.

Imports are read from the source (AST), those inside functions included.
"""
from __future__ import annotations

import ast
import pathlib
from collections import defaultdict

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "g3t_ros"

# Each top-level module or package of g3t_ros with its layer: a module may import from lower
# layers and from its own package, never from a higher layer or another package of its layer.
LAYERS = [
    ("features", "counting", "allocator", "settings"),
    ("frame", "chunk", "geometry"),
    ("io", "places"),
    ("model", "synth"),
    ("backends",),
    ("inference", "mapping"),
    ("eval",),
    ("offline", "ros"),
    ("view",),
    ("bench",),
    ("cli",),
]
LAYER = {part: level for level, parts in enumerate(LAYERS) for part in parts}
EXECUTABLES = ("bench", "cli")
PROCESS_SETTINGS = ("mallopt", "malloc_trim", "NUMPY_MADVISE_HUGEPAGE", "_set_madvise_hugepage")


def module_name(path: pathlib.Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, ast.Module]:
    return {module_name(p): ast.parse(p.read_text(), str(p)) for p in sorted(PACKAGE.rglob("*.py"))}


def imports_of(tree: ast.Module, known: set[str]) -> set[str]:
    """The g3t_ros modules ``tree`` imports anywhere (``from a import b`` counts as module a.b
    when that is a module, else as a)."""
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                found.add(sub if sub in known else node.module)
    return {name for name in found if name.split(".")[0] == "g3t_ros"}


def import_graph() -> dict[str, set[str]]:
    trees = modules()
    known = set(trees)
    return {name: imports_of(tree, known) - {name} for name, tree in trees.items()}


def top(name: str) -> str:
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_every_module_has_a_layer():
    assert {top(name) for name in import_graph()} - {""} == set(LAYER)


def test_no_import_runs_up_or_across_the_layers():
    offending = []
    for name, targets in import_graph().items():
        for target in targets:
            here, there = top(name), top(target)
            if there and here != there and (not here or LAYER[there] >= LAYER[here]):
                offending.append(f"{name} -> {target}")
    assert not offending, "\n".join(sorted(offending))


def test_no_import_cycles():
    graph = import_graph()
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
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
                cycles.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    assert not cycles, cycles


def test_command_line_code_lives_in_the_executables():
    offending = [name for name, tree in modules().items() if top(name) not in EXECUTABLES
                 and "argparse" in {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}]
    assert not offending, offending


def test_process_wide_settings_only_in_the_allocator():
    offending = defaultdict(set)
    for name, tree in modules().items():
        if name == "g3t_ros.allocator":
            continue
        for node in ast.walk(tree):
            text = node.attr if isinstance(node, ast.Attribute) else node.value if isinstance(node,
                                                                                              ast.Constant) else None
            if isinstance(text, str) and text in PROCESS_SETTINGS:
                offending[name].add(text)
    assert not offending, dict(offending)


def test_no_module_touches_the_private_state_of_another_class():
    """``x._name`` (x not self / cls) only where ``self._name`` is defined in the same module."""
    offending = []
    for name, tree in modules().items():
        own = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name)
               and n.value.id == "self"}
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
                    and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))
                    and node.attr not in own and name != "g3t_ros.allocator"):  # allocator: numpy's switch
                offending.append(f"{name}:{node.lineno} {ast.unparse(node)}")
    assert not offending, "\n".join(offending)


def test_the_architecture_check_sees_imports_inside_functions():
    tree = ast.parse("def f():\n    from g3t_ros.mapping.mapper import Mapper\n")
    assert imports_of(tree, {"g3t_ros.mapping.mapper"}) == {"g3t_ros.mapping.mapper"}
