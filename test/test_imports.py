"""The import structure of foci_ros, read from the source (ast; nothing is imported).

Layers, bottom to top: the core (``foci_ros/*.py``, ROS-free) -> ``foci_ros.ros`` (the node: the
only place that knows rclpy and message types) -> ``foci_ros.tools`` (CLI, benchmarks, demo).
An arrow may only point down, and there are no cycles.

What counts as an import: every ``import`` / ``from ... import`` statement, at module level and
inside functions alike (a function-level import is still a dependency, it only runs later),
except those under ``if TYPE_CHECKING:`` (never executed). Where a rule is about import time
(open3d in the core) the test says so.

Also here: the geometry helpers exist once (foci_ros/geometry.py), by name, by body and by the
formulas that give a copy away.
"""
from __future__ import annotations

import ast
import functools
from dataclasses import dataclass
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "foci_ros"

#: ROS Python packages: rclpy, message / interface packages, the ament index, tf2.
ROS_TOP_LEVEL = ("rclpy", "ament_index_python", "tf2_ros", "rcl_interfaces", "builtin_interfaces",
                 "launch", "launch_ros")

#: foci_ros/__main__.py is ``python -m foci_ros``: the CLI entry point, so it imports the tools.
ENTRY_POINTS = {"foci_ros.__main__"}


def is_ros_package(top: str) -> bool:
    return top in ROS_TOP_LEVEL or top.endswith("_msgs") or top.endswith("_srvs")


@dataclass(frozen=True)
class Import:
    target: str          # absolute module name, e.g. "foci_ros.geometry" or "numpy.linalg"
    module_level: bool   # False: inside a function (runs when the function does)
    line: int


def module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


MODULES: dict[str, Path] = {module_name(p): p for p in sorted(PKG.rglob("*.py"))}
#: each module's syntax tree, parsed once
TREES: dict[str, ast.Module] = {m: ast.parse(p.read_text(), filename=str(p)) for m, p in MODULES.items()}


def _resolve(module: str, node: ast.ImportFrom | ast.Import) -> list[str]:
    """Absolute names a statement imports (``from a import b``: ``a.b`` where that is a module)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if node.level:
        is_pkg = module in MODULES and MODULES[module].name == "__init__.py"
        base = module.split(".") if is_pkg else module.split(".")[:-1]
        base = base[:len(base) - (node.level - 1)]
        mod = ".".join(base + ([node.module] if node.module else []))
    else:
        mod = node.module or ""
    return [f"{mod}.{a.name}" if f"{mod}.{a.name}" in MODULES else mod for a in node.names]


def _is_type_checking(node: ast.AST) -> bool:
    test = getattr(node, "test", None)
    return isinstance(node, ast.If) and (getattr(test, "id", None) == "TYPE_CHECKING"
                                         or getattr(test, "attr", None) == "TYPE_CHECKING")


def imports_of(module: str, tree: ast.Module | None = None) -> list[Import]:
    """Every import statement of a module (its parsed ``tree`` by default), outside
    ``if TYPE_CHECKING:`` bodies (one pass)."""
    out: list[Import] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            out.extend(Import(t, not in_function, node.lineno) for t in _resolve(module, node))
            return
        in_function = in_function or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
        children = node.orelse if _is_type_checking(node) else ast.iter_child_nodes(node)
        for child in children:
            visit(child, in_function)

    visit(TREES[module] if tree is None else tree, False)
    return out


IMPORTS: dict[str, list[Import]] = {m: imports_of(m) for m in MODULES}


def layer(module: str) -> str:
    if module.startswith("foci_ros.ros"):
        return "ros"
    if module.startswith("foci_ros.tools"):
        return "tools"
    return "core"


def internal_target(target: str) -> str | None:
    """The foci_ros module an import resolves to (None for third-party ones)."""
    if target != "foci_ros" and not target.startswith("foci_ros."):
        return None
    while target not in MODULES:
        target = target.rsplit(".", 1)[0]
    return target


def violations(rule) -> list[str]:
    return [f"{MODULES[m].relative_to(PKG.parent)}:{imp.line}: {m} imports {imp.target}"
            for m, imps in IMPORTS.items() for imp in imps if rule(m, imp)]


# ----------------------------------------------------------------------------- the reader itself
def test_the_reader_sees_the_package():
    assert {"foci_ros.geometry", "foci_ros.planner", "foci_ros.ros.planner_node",
            "foci_ros.tools.cli"} <= set(MODULES)
    assert {"rclpy.lifecycle", "foci_ros.ros.conversions"} <= {i.target for i in IMPORTS["foci_ros.ros.planner_node"]}


def test_the_reader_resolves_levels_functions_and_type_checking():
    source = """
from typing import TYPE_CHECKING
import numpy as np
from . import conversions as conv
from ..geometry import wrap_angle
if TYPE_CHECKING:
    from ..tools import plot
else:
    import json

def f():
    from ..planner import Planner
    import open3d
"""
    got = {(i.target, i.module_level) for i in imports_of("foci_ros.ros.fake", ast.parse(source))}
    assert got == {("typing", True), ("numpy", True), ("foci_ros.ros.conversions", True),
                   ("foci_ros.geometry", True), ("json", True), ("foci_ros.planner", False),
                   ("open3d", False)}


# ----------------------------------------------------------------------------- layers
def test_core_never_imports_ros_or_tools():
    bad = violations(lambda m, i: layer(m) == "core" and m not in ENTRY_POINTS
                     and (internal_target(i.target) or "").startswith(("foci_ros.ros", "foci_ros.tools")))
    assert not bad, "\n".join(bad)


def test_core_imports_without_rclpy_or_open3d():
    """No rclpy or message package anywhere in the core; no ROS package and no open3d at module
    level, so ``import foci_ros.<core module>`` works on a machine without them (the ament index
    is looked up inside config.default_config_path, with a fallback; open3d inside the functions
    that use it)."""
    def ros_node_or_messages(top: str) -> bool:
        return top == "rclpy" or (is_ros_package(top) and top not in ("ament_index_python",))

    bad = violations(lambda m, i: layer(m) == "core" and ros_node_or_messages(i.target.split(".")[0]))
    bad += violations(lambda m, i: layer(m) == "core" and i.module_level
                      and (is_ros_package(i.target.split(".")[0]) or i.target.split(".")[0] == "open3d"))
    assert not bad, "\n".join(bad)


def test_ros_never_imports_tools():
    bad = violations(lambda m, i: layer(m) == "ros"
                     and (internal_target(i.target) or "").startswith("foci_ros.tools"))
    assert not bad, "\n".join(bad)


def test_tools_reach_ros_only_through_foci_ros_ros():
    """foci_ros.ros is the only place that knows rclpy and message types (ros/__init__.py says
    so): the demo and the soak test talk to the node through foci_ros.ros.client."""
    bad = violations(lambda m, i: layer(m) == "tools" and is_ros_package(i.target.split(".")[0]))
    assert not bad, "\n".join(bad)


# ----------------------------------------------------------------------------- cycles
def internal_graph(module_level_only: bool = False) -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for m, imps in IMPORTS.items():
        for imp in imps:
            t = internal_target(imp.target)
            if t is not None and t != m and (imp.module_level or not module_level_only):
                graph[m].add(t)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles_function_level_imports_included():
    found = cycles(internal_graph())
    assert not found, found


def test_the_package_root_imports_nothing():
    """``import foci_ros`` (any submodule imports it first) pulls in nothing else."""
    assert [i.target for i in IMPORTS["foci_ros"]] in ([], ["__future__"])


# ----------------------------------------------------------------------------- geometry once
GEOMETRY = "foci_ros.geometry"


@functools.lru_cache(maxsize=None)
def nodes_of(module: str) -> tuple[ast.AST, ...]:
    """Every node of a module's tree (walked once)."""
    return tuple(ast.walk(TREES[module]))


@functools.lru_cache(maxsize=1)
def function_defs() -> list[tuple[str, ast.FunctionDef]]:
    """Every function and method (nested ones too) of every module: (module, node)."""
    return [(m, node) for m in TREES for node in nodes_of(m)
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))]


def _shape(fn: ast.FunctionDef) -> tuple[str, ...]:
    """The node types of a body in walk order: equal for equal code under other names (cheap)."""
    return tuple(type(n).__name__ for stmt in _body(fn) for n in ast.walk(stmt))


def _body(fn: ast.FunctionDef) -> list[ast.stmt]:
    """The statements of a function without its docstring."""
    body = list(fn.body)
    if body and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant) \
            and isinstance(body[0].value.value, str):
        body = body[1:]
    return body


def normalised_body(fn: ast.FunctionDef) -> str:
    """The body without its docstring, with every name, argument and attribute renamed by order
    of appearance: two functions with this equal are the same code under other names."""
    body = _body(fn)
    names: dict[str, str] = {a.arg: f"a{i}" for i, a in enumerate(fn.args.args + fn.args.kwonlyargs)}

    def rename(s: str) -> str:
        return names.setdefault(s, f"n{len(names)}")

    class Renamer(ast.NodeTransformer):
        def visit_Name(self, node: ast.Name) -> ast.AST:
            return ast.copy_location(ast.Name(id=rename(node.id), ctx=node.ctx), node)

        def visit_arg(self, node: ast.arg) -> ast.AST:
            return ast.copy_location(ast.arg(arg=rename(node.arg)), node)

    module = ast.Module(body=[Renamer().visit(ast.parse(ast.unparse(s)).body[0]) for s in body],
                        type_ignores=[])
    return ast.dump(module, annotate_fields=False)


def geometry_functions() -> dict[str, ast.FunctionDef]:
    return {fn.name: fn for m, fn in function_defs() if m == GEOMETRY}


#: helpers that must be written in geometry.py only, and the names their former copies had
GEOMETRY_HELPERS = ("wrap_angle", "rigid_inverse", "hat", "so3_exp", "so3_log", "rotmat_to_quat",
                    "quat_to_rotmat", "quat_multiply", "nearest_rotation", "xyzyaw_to_matrix",
                    "matrix_to_xyzyaw", "integrate_twist", "interpolate_pose")
FORMER_NAMES = ("wrap", "inverse", "_inv", "_hat", "_so3_exp", "_so3_log", "_normalise_quats",
                "_nearest_rotation")


def test_geometry_helpers_are_defined_once_by_name():
    geo = geometry_functions()
    assert set(GEOMETRY_HELPERS) <= set(geo), set(GEOMETRY_HELPERS) - set(geo)
    bad = [f"{m}.{fn.name} (line {fn.lineno})" for m, fn in function_defs()
           if m != GEOMETRY and fn.name in GEOMETRY_HELPERS + FORMER_NAMES]
    assert not bad, bad


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
def test_geometry_helpers_are_defined_once_by_body():
    geo = {normalised_body(fn): name for name, fn in geometry_functions().items()}
    shapes = {_shape(fn) for fn in geometry_functions().values()}
    bad = [f"{m}.{fn.name} (line {fn.lineno}) is geometry.{geo[b]}" for m, fn in function_defs()
           if m != GEOMETRY and _shape(fn) in shapes and (b := normalised_body(fn)) in geo]
    assert not bad, bad


def test_body_comparison_sees_through_renaming():
    a = ast.parse("def f(x):\n    '''doc'''\n    y = x + 1\n    return y * 2\n").body[0]
    b = ast.parse("def g(z):\n    w = z + 1\n    return w * 2\n").body[0]
    c = ast.parse("def h(z):\n    w = z + 2\n    return w * 2\n").body[0]
    assert normalised_body(a) == normalised_body(b) != normalised_body(c)


# Formulas that give a copy away, wherever they stand (inline too).
def _is_two_pi(node: ast.AST) -> bool:
    """``2 * pi`` / ``pi * 2`` (``math.pi``, ``np.pi``, a bare ``pi``; 2 or 2.0)."""
    def is_pi(n: ast.AST) -> bool:
        return getattr(n, "attr", None) == "pi" or getattr(n, "id", None) == "pi"

    def is_two(n: ast.AST) -> bool:
        return isinstance(n, ast.Constant) and n.value == 2
    return (isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mult)
            and ((is_two(node.left) and is_pi(node.right)) or (is_pi(node.left) and is_two(node.right))))


def _angle_wraps(nodes: tuple[ast.AST, ...]) -> list[int]:
    """``x % (2 pi)`` and ``math.remainder(x, 2 pi)``."""
    out = []
    for node in nodes:
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mod) and _is_two_pi(node.right):
            out.append(node.lineno)
        if isinstance(node, ast.Call) and getattr(node.func, "attr", None) in ("remainder", "fmod") \
                and len(node.args) == 2 and _is_two_pi(node.args[1]):
            out.append(node.lineno)
    return out


def _rodrigues(nodes: tuple[ast.AST, ...]) -> list[int]:
    """``sin(th) / th`` (the Rodrigues coefficient)."""
    out = []
    for node in nodes:
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div) and isinstance(node.left, ast.Call) \
                and getattr(node.left.func, "attr", None) == "sin" and len(node.left.args) == 1 \
                and ast.dump(node.left.args[0]) == ast.dump(node.right):
            out.append(node.lineno)
    return out


def _rigid_inverses(nodes: tuple[ast.AST, ...]) -> list[int]:
    """``-R.T @ t``: the translation of a rigid inverse."""
    def neg_transpose(n: ast.AST) -> bool:
        return (isinstance(n, ast.UnaryOp) and isinstance(n.op, ast.USub)
                and getattr(n.operand, "attr", None) == "T")

    out = []
    for node in nodes:
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.MatMult) and neg_transpose(node.left):
            out.append(node.lineno)        # (-R.T) @ t, as Python parses -R.T @ t
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub) and isinstance(node.operand, ast.BinOp) \
                and isinstance(node.operand.op, ast.MatMult) and getattr(node.operand.left, "attr", None) == "T":
            out.append(node.lineno)        # -(R.T @ t)
    return out


def _signed_terms(node: ast.AST) -> list[ast.AST]:
    """The terms of a chain of + and -: ``1 + a - b - c`` -> [1, a, b, c]."""
    if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Add, ast.Sub)):
        return _signed_terms(node.left) + [node.right]
    return [node]


def _quaternion_matrices(nodes: tuple[ast.AST, ...]) -> list[int]:
    """Shepperd's candidates ``1 + r00 - r11 - r22`` (matrix -> quaternion) and
    ``1 - 2 (y y + z z)`` (quaternion -> matrix)."""
    out = []
    for node in nodes:
        if not (isinstance(node, ast.BinOp) and isinstance(node.op, ast.Sub)):
            continue
        terms = _signed_terms(node)
        if len(terms) == 4 and isinstance(terms[0], ast.Constant) and terms[0].value == 1 \
                and all(isinstance(t, (ast.Name, ast.Subscript)) for t in terms[1:]):
            out.append(node.lineno)
        r = node.right
        if isinstance(node.left, ast.Constant) and node.left.value == 1 and isinstance(r, ast.BinOp) \
                and isinstance(r.op, ast.Mult) and isinstance(r.left, ast.Constant) and r.left.value == 2 \
                and isinstance(r.right, ast.BinOp) and isinstance(r.right.op, ast.Add):
            out.append(node.lineno)
    return out


@pytest.mark.parametrize("detector", [_angle_wraps, _rodrigues, _rigid_inverses, _quaternion_matrices],
                         ids=["angle wrapping", "Rodrigues", "rigid inverse", "matrix<->quaternion"])
def test_geometry_formulas_stand_only_in_geometry(detector):
    assert detector(nodes_of(GEOMETRY)), "the detector no longer finds the formula in geometry.py itself"
    bad = [f"{MODULES[m].relative_to(PKG.parent)}:{line}" for m in MODULES if m != GEOMETRY
           for line in detector(nodes_of(m))]
    assert not bad, bad


# ----------------------------------------------------------------------------- the judge and the guess builder once
def _core(m: str) -> bool:
    return layer(m) == "core"


def _calls(module: str, name: str) -> list[int]:
    """Lines of ``module`` that call ``name(...)`` or ``x.name(...)``."""
    out = []
    for node in nodes_of(module):
        if isinstance(node, ast.Call):
            f = node.func
            if (isinstance(f, ast.Name) and f.id == name) or (isinstance(f, ast.Attribute) and f.attr == name):
                out.append(node.lineno)
    return out


@pytest.mark.slow  # >= 0.3 s (test-fast stays under 40 s)
@pytest.mark.parametrize("name", ["judge", "guess_path", "fit_guess"])
def test_the_judge_and_the_guess_builder_exist_once(name):
    """The verdict on a solved trajectory (check, limits, goal: ``Planner.judge``) and the guess
    (A* on the world's grid, its spline fit) are written once, in planner.py; the replanner and
    the live follower call them (no copy under the same name or the same body elsewhere)."""
    defs = [(m, fn) for m, fn in function_defs() if _core(m) and fn.name == name]
    assert [m for m, _ in defs] == ["foci_ros.planner"], defs
    shape, body = _shape(defs[0][1]), normalised_body(defs[0][1])
    copies = [f"{m}.{fn.name}" for m, fn in function_defs()      # the cheap shape first
              if (m, fn) != defs[0] and _shape(fn) == shape and normalised_body(fn) == body]
    assert not copies, copies
    assert _calls("foci_ros.replan", name) or name == "guess_path" and _calls("foci_ros.follow", name), \
        f"the replanner no longer calls Planner.{name}: a second copy?"


def test_the_a_star_search_runs_only_through_the_guess_builder():
    """In the core, only planner.py (the guess builder) calls the A* search ``plan_path``."""
    callers = sorted(m for m in MODULES if _core(m) and m != "foci_ros.guess" and _calls(m, "plan_path"))
    assert callers == ["foci_ros.planner"], callers


def test_result_codes_are_one_enum_and_text_only_at_the_boundary():
    """Result codes are :class:`ResultCode` (Nav2's numbers) in the core and the node: no code
    name is written as a string literal outside result_codes.py, except where text leaves the
    package (the action client's status names, the soak's and the evaluation's JSON/diagnostics
    readers)."""
    import re
    from foci_ros.result_codes import ResultCode
    names = "|".join(c.name for c in ResultCode)
    literal = re.compile(rf"[\"']({names})[\"']")
    boundary = {"result_codes.py", "ros/client.py", "tools/soak.py"}
    bad = []
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG).as_posix()
        if rel in boundary:
            continue
        for i, line in enumerate(path.read_text().splitlines(), 1):
            code = line.split("#", 1)[0]
            if literal.search(code) and '"""' not in code and not code.lstrip().startswith(("f\"", "\"")):
                bad.append(f"{rel}:{i}: {line.strip()}")
    assert not bad, bad
    assert int(ResultCode.NO_VALID_PATH) == 208 and f"{ResultCode.TIMEOUT}" == str(ResultCode.TIMEOUT) == "TIMEOUT"
    assert ResultCode.parse("CANCELED") is ResultCode.CANCELED and ResultCode.parse(210) is ResultCode.INVALID_INPUT
