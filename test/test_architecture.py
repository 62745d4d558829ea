"""The import rule of the layers (docs/architecture.md), checked on the source.

Every ``import`` in gmmkvs_ros/ is read with :mod:`ast`, module-level and lazy (inside a
function) alike, and checked against the allowed layer graph; module-level imports must
form no cycle. A new module or import that breaks the layering fails here, named.
"""
from __future__ import annotations

import ast
import sys
from collections import defaultdict
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "gmmkvs_ros"

#: layer -> the layers it may import (besides itself). Lowest first: the data flow.
ALLOWED = {
    "data": set(),
    "learning": {"data"},
    "robot": {"data", "learning"},
    "app": {"data", "learning", "robot"},
    "experiments": {"data", "learning", "robot", "app"},
    "core": {"data", "learning", "robot", "experiments"},  # the public-API facade
    "ros": {"data", "learning", "robot", "app"},
    "cli": {"data", "learning", "robot", "app", "experiments", "ros", "core"},
}
#: gmmkvs_ros/errors.py, the error hierarchy's bases: it imports nothing, every layer raises them.
ALLOWED = {"errors": set(), **{layer: deps | {"errors"} for layer, deps in ALLOWED.items()}}
#: third-party roots only the ROS adapter layer (and the CLI that drives the graph) may import.
#: ament_index_python is not among them: it is a pure-Python file lookup (data/paths.py uses
#: it, optionally, to find the installed share folder).
ROS_ROOTS = ("rclpy", "rosidl_runtime_py", "launch", "launch_ros", "rosbag2_py")
ROS_MAY = {"ros", "cli"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path):
    """(imported module name, line, module-level?) for every import in ``path``."""
    name = _module_name(path)
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    toplevel = {id(n) for n in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno, id(node) in toplevel
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package[: len(package) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            yield base, node.lineno, id(node) in toplevel
            for alias in node.names:  # `from pkg import module`
                candidate = f"{base}.{alias.name}"
                if _is_module(candidate):
                    yield candidate, node.lineno, id(node) in toplevel


def _is_module(dotted: str) -> bool:
    if not dotted.startswith("gmmkvs_ros"):
        return False
    rel = Path(*dotted.split(".")[1:])
    return (PACKAGE / rel).with_suffix(".py").is_file() or (PACKAGE / rel / "__init__.py").is_file()


def _layer(dotted: str) -> str | None:
    parts = dotted.split(".")
    return parts[1] if parts[0] == "gmmkvs_ros" and len(parts) > 1 and parts[1] in ALLOWED else None


SOURCES = sorted(PACKAGE.rglob("*.py"))


def test_every_module_belongs_to_a_layer():
    stray = [str(p.relative_to(PACKAGE)) for p in SOURCES
             if p.parent == PACKAGE and p.name != "__init__.py" and p.stem not in ALLOWED]
    assert not stray, f"modules outside the layers (put them in one of {sorted(ALLOWED)}): {stray}"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_follow_the_layer_rule(path):
    src = _layer(_module_name(path))
    if src is None:  # gmmkvs_ros/__init__.py
        return
    bad = []
    for target, line, _ in _imports(path):
        dst = _layer(target)
        if dst is not None and dst != src and dst not in ALLOWED[src]:
            bad.append(f"line {line}: {src} may not import {target} ({dst})")
        root = target.split(".")[0]
        if (root in ROS_ROOTS or root.endswith("_msgs") or root.endswith("_interfaces")) \
                and src not in ROS_MAY:
            bad.append(f"line {line}: {src} may not import ROS ({target})")
    assert not bad, f"{path.relative_to(PACKAGE.parent)}:\n  " + "\n  ".join(bad)


def test_module_level_imports_have_no_cycle():
    graph: dict[str, set[str]] = defaultdict(set)
    for path in SOURCES:
        me = _module_name(path)
        for target, _, toplevel in _imports(path):
            if toplevel and _is_module(target) and target != me:
                graph[me].add(target)
    # Tarjan's strongly connected components (iterative, so deep chains cannot overflow)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    cycles: list[list[str]] = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        item = stack.pop()
                        on_stack.discard(item)
                        component.append(item)
                        if item == node:
                            break
                    if len(component) > 1:
                        cycles.append(sorted(component))
    assert not cycles, f"import cycles: {cycles}"


def test_the_checker_sees_a_forbidden_import(tmp_path, monkeypatch):
    """The rule itself can fail: a planted data -> ros import is reported."""
    fake = tmp_path / "gmmkvs_ros" / "data"
    fake.mkdir(parents=True)
    (tmp_path / "gmmkvs_ros" / "__init__.py").write_text("")
    (fake / "__init__.py").write_text("")
    (fake / "leak.py").write_text("def f():\n    import rclpy\n    from gmmkvs_ros.ros import conversions\n")
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", tmp_path / "gmmkvs_ros")
    with pytest.raises(AssertionError, match="may not import ROS.*\n.*may not import gmmkvs_ros.ros"):
        test_imports_follow_the_layer_rule(fake / "leak.py")


#: Modules allowed over MAX_MODULE_LINES, each with its reason (docs/architecture.md).
MODULE_SIZE_EXCEPTIONS = {
    "ros/nodes/generator.py": "the ROS adapter around the single path to the controller "
                              "(_send_to_controller, ~/generate, ~/stop and their locks): kept "
                              "in one module so that path reads in one place; its parameters, "
                              "planning, answers and stop choices live elsewhere",
}
MAX_MODULE_LINES = 600
#: Longest function body, in lines from ``def`` to its end, the docstring not counted.
MAX_FUNCTION_LINES = 80


def _function_lengths(path: Path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            length = node.end_lineno - node.lineno + 1
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) \
                    and isinstance(first.value.value, str):
                length -= first.end_lineno - first.lineno + 1
            yield node.name, node.lineno, length


def test_modules_and_functions_stay_small():
    too_long = []
    for path in SOURCES:
        rel = str(path.relative_to(PACKAGE))
        lines = path.read_text(encoding="utf-8").count("\n")
        if lines > MAX_MODULE_LINES and rel not in MODULE_SIZE_EXCEPTIONS:
            too_long.append(f"{rel}: {lines} lines (> {MAX_MODULE_LINES})")
        for name, line, length in _function_lengths(path):
            if length > MAX_FUNCTION_LINES:
                too_long.append(f"{rel}:{line} {name}(): {length} lines (> {MAX_FUNCTION_LINES})")
    assert not too_long, "split these, or name them with a reason:\n  " + "\n  ".join(too_long)


def test_every_size_exception_is_still_needed():
    for rel in MODULE_SIZE_EXCEPTIONS:
        lines = (PACKAGE / rel).read_text(encoding="utf-8").count("\n")
        assert lines > MAX_MODULE_LINES, f"{rel} is {lines} lines now: drop its exception"
