"""The import rule of the layers (docs/architecture.md), checked on the source.

Every ``import`` in gmmkvs_ros/ is read with :mod:`ast`, module-level and lazy (inside a
function) alike, and checked against the allowed layer graph; module-level imports must
form no cycle. A new module or import that breaks the layering fails here, named.
"""
from __future__ import annotations

import ast
import functools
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
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    toplevel = {id(n) for n in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno, id(node) in toplevel
        elif isinstance(node, ast.ImportFrom):
            base = _from_module(node, path)
            yield base, node.lineno, id(node) in toplevel
            for alias in node.names:  # `from pkg import module`
                candidate = f"{base}.{alias.name}"
                if _is_module(candidate):
                    yield candidate, node.lineno, id(node) in toplevel


def _from_module(node: ast.ImportFrom, path: Path) -> str:
    """The absolute module name a ``from ... import`` statement in ``path`` reads from."""
    base = node.module or ""
    if node.level:
        name = _module_name(path)
        package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        anchor = package[: len(package) - node.level + 1]
        base = ".".join(anchor + ([base] if base else []))
    return base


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


# ------------------------------------------------------------------------- re-export shims
#: The only modules whose job is to name what lives elsewhere (documented API), with the
#: reason. Everywhere else a name is imported from the module that defines it, so the
#: layout says where code lives.
FACADES = {
    "core/__init__.py": "the public ROS-free API in one import (lazy, from its _EXPORTS table)",
}
#: Code outside the package whose imports of the package are checked as well.
IMPORTERS = sorted(p for folder in ("test", "bench", "docs")
                   for p in (PACKAGE.parent / folder).rglob("*.py"))


@functools.lru_cache(maxsize=None)
def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def _module_path(dotted: str) -> Path | None:
    if dotted != "gmmkvs_ros" and not _is_module(dotted):
        return None
    rel = Path(*dotted.split(".")[1:])
    py = (PACKAGE / rel).with_suffix(".py")
    return py if dotted != "gmmkvs_ros" and py.is_file() else PACKAGE / rel / "__init__.py"


def _defined(tree: ast.Module) -> set[str]:
    """Names a module binds itself at module level (def, class, assignment), not by import."""
    names: set[str] = set()
    todo = list(tree.body)
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign, ast.AugAssign)):
            for target in node.targets if isinstance(node, ast.Assign) else [node.target]:
                names.update(n.id for n in ast.walk(target) if isinstance(n, ast.Name))
        elif isinstance(node, ast.If):
            todo += node.body + node.orelse
        elif isinstance(node, ast.Try):
            todo += node.body + node.orelse + node.finalbody
            todo += [stmt for handler in node.handlers for stmt in handler.body]
    return names


def _used(tree: ast.Module) -> set[str]:
    """Names the module's code reads, quoted annotations included (``__all__`` is no use)."""
    used = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            a = node.args
            annotations = [node.returns] + [arg.annotation for arg in
                                            a.posonlyargs + a.args + a.kwonlyargs + [a.vararg, a.kwarg]
                                            if arg is not None]
        elif isinstance(node, ast.AnnAssign):
            annotations = [node.annotation]
        else:
            continue
        for part in (p for ann in annotations if ann is not None for p in ast.walk(ann)):
            if isinstance(part, ast.Constant) and isinstance(part.value, str):
                try:
                    quoted = ast.parse(part.value, mode="eval")
                except SyntaxError:
                    continue
                used.update(n.id for n in ast.walk(quoted) if isinstance(n, ast.Name))
    return used


def _dunder_all(tree: ast.Module) -> list[str] | None:
    """The names in ``__all__`` ([] without one; None when it is not a literal list)."""
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else \
            [node.target] if isinstance(node, ast.AnnAssign) else []
        if any(isinstance(t, ast.Name) and t.id == "__all__" for t in targets):
            try:
                return list(ast.literal_eval(node.value))
            except ValueError:
                return None
    return []


def _home(module: str, name: str, depth: int = 0) -> str | None:
    """The module that defines ``name`` as ``module`` sees it (following its imports)."""
    path = _module_path(module)
    if path is None or depth > 20:
        return None
    tree = _tree(path)
    if name in _defined(tree):
        return module
    for node in tree.body:
        if isinstance(node, ast.ImportFrom):
            for alias in node.names:
                if (alias.asname or alias.name) == name:
                    return _home(_from_module(node, path), alias.name, depth + 1)
    return None


def _re_exports(path: Path) -> list[str]:
    """A package module's re-export shims: imported package names it does not use, and
    ``__all__`` names it does not define."""
    tree = _tree(path)
    used, bad = _used(tree), []
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and _from_module(node, path).startswith("gmmkvs_ros"):
            source = _from_module(node, path)
            bad += [f"line {node.lineno}: {alias.asname or alias.name} is imported from {source} "
                    f"and not used here" for alias in node.names
                    if (alias.asname or alias.name) not in used]
    names = _dunder_all(tree)
    if names is None:
        bad.append("__all__ is not a literal list of names, so it cannot be checked")
    defined, me = _defined(tree), _module_name(path)
    bad += [f"__all__ lists {name}, which this module does not define" for name in names or ()
            if name not in defined and not _is_module(f"{me}.{name}")]
    return bad


def _misplaced_imports(path: Path) -> list[str]:
    """``from gmmkvs_ros.X import name`` (module level or lazy) where X does not define name."""
    bad = []
    for node in ast.walk(_tree(path)):
        if not isinstance(node, ast.ImportFrom):
            continue
        source = _from_module(node, path)
        target = _module_path(source) if source.startswith("gmmkvs_ros") else None
        if target is None or str(target.relative_to(PACKAGE)) in FACADES:
            continue
        defined = _defined(_tree(target))
        for alias in node.names:
            if alias.name not in defined and not _is_module(f"{source}.{alias.name}"):
                home = _home(source, alias.name)
                bad.append(f"line {node.lineno}: {alias.name} is imported from {source}, which does "
                           f"not define it" + (f" ({home} does)" if home else ""))
    return bad


@pytest.mark.parametrize("path", [p for p in SOURCES if str(p.relative_to(PACKAGE)) not in FACADES],
                         ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_module_re_exports(path):
    bad = _re_exports(path)
    assert not bad, (f"{path.relative_to(PACKAGE.parent)} re-exports (let its users import from "
                     f"the defining module, or list it in FACADES with a reason):\n  " + "\n  ".join(bad))


@pytest.mark.parametrize("path", SOURCES + IMPORTERS, ids=lambda p: str(p.relative_to(PACKAGE.parent)))
def test_imports_name_the_defining_module(path):
    bad = _misplaced_imports(path)
    assert not bad, f"{path.relative_to(PACKAGE.parent)}:\n  " + "\n  ".join(bad)


def test_the_facade_names_the_defining_modules():
    """core/__init__.py's table points at the module defining each name, not at a shim."""
    tree = _tree(PACKAGE / "core" / "__init__.py")
    table = next(ast.literal_eval(n.value) for n in tree.body if isinstance(n, ast.AnnAssign | ast.Assign)
                 and any(isinstance(t, ast.Name) and t.id == "_EXPORTS"
                         for t in (n.targets if isinstance(n, ast.Assign) else [n.target])))
    bad = [f"{name}: {module} does not define it ({_home(module, name)} does)"
           for name, module in table.items() if name not in _defined(_tree(_module_path(module)))]
    assert not bad, "core._EXPORTS:\n  " + "\n  ".join(bad)


def test_the_checker_sees_a_planted_shim(tmp_path, monkeypatch):
    """The shim checks can fail: a planted re-export and an import through it are reported,
    while the same name imported from its home and used passes."""
    pkg = tmp_path / "gmmkvs_ros"
    (pkg / "data").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "data" / "__init__.py").write_text("")
    files = {"home": "X = 1\n",
             "shim": "from gmmkvs_ros.data.home import X\n__all__ = ['X']\n",
             "user": "def f():\n    from gmmkvs_ros.data.shim import X\n    return X\n",
             "fine": "from gmmkvs_ros.data.home import X\n\nY: 'list[X]' = []\n"}
    for name, text in files.items():
        (pkg / "data" / f"{name}.py").write_text(text)
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", pkg)
    with pytest.raises(AssertionError, match=r"line 1: X is imported from gmmkvs_ros\.data\.home "
                                             r"and not used here\n\s*__all__ lists X, which"):
        test_no_module_re_exports(pkg / "data" / "shim.py")
    with pytest.raises(AssertionError, match=r"line 2: X is imported from gmmkvs_ros\.data\.shim, "
                                             r"which does not define it \(gmmkvs_ros\.data\.home does\)"):
        test_imports_name_the_defining_module(pkg / "data" / "user.py")
    for name in ("home", "fine"):
        test_no_module_re_exports(pkg / "data" / f"{name}.py")
        test_imports_name_the_defining_module(pkg / "data" / f"{name}.py")
