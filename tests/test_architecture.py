"""The layering rules of the three packages, read from the source with `ast` (nothing is imported).

- no import cycle among the modules of mix3d_core, mix3d_ros and sim_bridge (imports inside
  functions count: they close a cycle the moment they run; `if TYPE_CHECKING:` imports do not);
- mix3d_core depends on no robot: no file imports `sim_bridge` or `rclpy`, in any form
  (`import`, `from ... import`, `importlib.import_module("...")`, `__import__("...")`,
  `importlib.util.find_spec("...")`); environments reach it through `mix3d_core.envs`;
- sim_bridge keeps its ROS node apart: only `sim_bridge.ros` imports rclpy, a ROS message
  package or mix3d_ros, so the sim (env, tasks, expert, chunk executor) runs without ROS;
- the rooms of mix3d_ros import one way: cli -> graph -> nodes -> the package top
  (docs/architecture.md, "Rooms and imports");
- the file-size budget: no package file over 350 lines (its own test, `-k file_size_budget`).
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = {"mix3d_core": REPO / "mix3d_core" / "mix3d_core", "mix3d_ros": REPO / "mix3d_ros" / "mix3d_ros",
            "sim_bridge": REPO / "sim_bridge" / "sim_bridge"}
FORBIDDEN_IN_CORE = ("sim_bridge", "rclpy")
# what only sim_bridge.ros may import: rclpy, the packages of generated ROS messages, mix3d_ros
ROS_ONLY_IN_SIM_ROS = ("rclpy", "rcl_interfaces", "builtin_interfaces", "std_msgs", "sensor_msgs",
                       "trajectory_msgs", "rosgraph_msgs", "mix3d_msgs", "mix3d_ros")
# mix3d_ros rooms, lowest first: a module may import its own room and the rooms before it
ROS_ROOMS = ("", "nodes", "graph", "cli")  # "" = the package top (transport, qos_bridge, input_guard)
MAX_LINES = 350
# calls whose first (string) argument names a module that gets imported or looked up
_IMPORT_CALLS = {"import_module", "__import__", "find_spec"}


def _module_files() -> dict[str, Path]:
    """Dotted module name -> file, for every .py file of the three packages."""
    out = {}
    for pkg, root in PACKAGES.items():
        for path in sorted(root.rglob("*.py")):
            parts = [pkg, *path.relative_to(root).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


MODULES = _module_files()


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or \
        (isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _runtime_nodes(tree: ast.AST):
    """Every node of `tree` except the bodies of `if TYPE_CHECKING:` blocks."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                stack.extend(child.orelse)
            else:
                stack.append(child)


def imported_names(module: str, path: Path) -> list[tuple[str, int]]:
    """(dotted name, line) of everything `path` imports at run time, relative imports resolved."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    names = []
    for node in _runtime_nodes(tree):
        if isinstance(node, ast.Import):
            names += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(base + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            # `from pkg import sub` needs pkg.sub, not pkg's __init__ (which may be importing pkg.sub
            # right now); `from pkg import name` resolves to pkg itself in `import_graph`
            names += [(f"{base}.{a.name}", node.lineno) for a in node.names]
        elif isinstance(node, ast.Call):
            fn = node.func
            fname = fn.attr if isinstance(fn, ast.Attribute) else fn.id if isinstance(fn, ast.Name) else ""
            if fname in _IMPORT_CALLS and node.args and isinstance(node.args[0], ast.Constant) \
                    and isinstance(node.args[0].value, str):
                names.append((node.args[0].value, node.lineno))
    return names


def import_graph() -> dict[str, set[str]]:
    """Module -> the modules of the three packages it imports (a name resolves to its longest
    module prefix: `from a.b import C` is an edge to a.b, `from a import b` to a.b if b is a module)."""
    graph: dict[str, set[str]] = {}
    for module, path in MODULES.items():
        deps = set()
        for name, _ in imported_names(module, path):
            parts = name.split(".")
            for n in range(len(parts), 0, -1):
                target = ".".join(parts[:n])
                if target in MODULES:
                    if target != module:
                        deps.add(target)
                    break
        graph[module] = deps
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle as a path [m0, m1, ..., m0], or None (iterative DFS, white/grey/black)."""
    state: dict[str, int] = {}
    for start in sorted(graph):
        if state.get(start):
            continue
        state[start] = 1
        stack = [(start, iter(sorted(graph[start])))]
        path = [start]
        while stack:
            node, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                state[node] = 2
                stack.pop()
                path.pop()
            elif state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            elif not state.get(nxt):
                state[nxt] = 1
                stack.append((nxt, iter(sorted(graph.get(nxt, ())))))
                path.append(nxt)
    return None


def test_the_graph_reader_sees_function_level_and_string_imports(tmp_path):
    # the checks below are only as good as the reader: a cycle closed inside a function, an
    # importlib string and a relative import must all show up, a TYPE_CHECKING import must not
    src = tmp_path / "m.py"
    src.write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import hidden\n"
                   "def f():\n    import importlib\n    from . import sibling\n"
                   "    return importlib.import_module('rclpy.node')\n")
    names = {n for n, _ in imported_names("pkg.m", src)}
    assert {"importlib", "pkg.sibling", "rclpy.node"} <= names and not any(n.startswith("hidden") for n in names)
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle_among_the_packages():
    assert len(MODULES) > 100, f"found only {len(MODULES)} modules; is the layout as expected?"
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_mix3d_core_imports_no_robot_and_no_ros():
    offenders = []
    for module, path in MODULES.items():
        if not module.startswith("mix3d_core"):
            continue
        for name, line in imported_names(module, path):
            if name.split(".")[0] in FORBIDDEN_IN_CORE:
                offenders.append(f"{path.relative_to(REPO)}:{line} imports {name}")
    assert not offenders, ("mix3d_core must reach robots through mix3d_core.envs (entry points), never "
                           "import them:\n" + "\n".join(offenders))


@pytest.mark.parametrize("package", sorted(PACKAGES))
def test_file_size_budget_no_package_file_over_350_lines(package):
    """Run alone with `-k file_size_budget`; it lists every offender with its line count."""
    over = sorted((n, str(p.relative_to(REPO))) for p in PACKAGES[package].rglob("*.py")
                  if (n := len(p.read_text().splitlines())) > MAX_LINES)
    assert not over, f"{package} files over {MAX_LINES} lines (split them by responsibility):\n" + \
        "\n".join(f"  {n:5d}  {p}" for n, p in reversed(over))


def test_only_sim_bridge_ros_imports_ros():
    offenders, ros_modules = [], 0
    for module, path in MODULES.items():
        if not module.startswith("sim_bridge"):
            continue
        if module == "sim_bridge.ros" or module.startswith("sim_bridge.ros."):
            ros_modules += 1
            continue
        for name, line in imported_names(module, path):
            if name.split(".")[0] in ROS_ONLY_IN_SIM_ROS:
                offenders.append(f"{path.relative_to(REPO)}:{line} imports {name}")
    assert ros_modules >= 2, "sim_bridge.ros (the sim node) not found; is the layout as expected?"
    assert not offenders, ("only sim_bridge/ros/ may import ROS (rclpy, message packages, mix3d_ros); "
                           "move the ROS code there:\n" + "\n".join(offenders))


def _ros_room(module: str) -> int:
    """Rank in ROS_ROOMS of a mix3d_ros module (its first subpackage, or the top)."""
    parts = module.split(".")
    room = parts[1] if len(parts) > 1 and parts[1] in ROS_ROOMS else ""
    return ROS_ROOMS.index(room)


def test_mix3d_ros_rooms_import_one_way():
    graph = import_graph()
    ros = {m: deps for m, deps in graph.items() if m.startswith("mix3d_ros.")}
    assert {_ros_room(m) for m in ros} == set(range(len(ROS_ROOMS))), "a mix3d_ros room is missing"
    upward = [f"{m} ({ROS_ROOMS[_ros_room(m)] or 'top'}) imports {d} ({ROS_ROOMS[_ros_room(d)] or 'top'})"
              for m, deps in sorted(ros.items()) for d in sorted(deps)
              if d.startswith("mix3d_ros.") and _ros_room(d) > _ros_room(m)]
    assert not upward, "mix3d_ros imports run cli -> graph -> nodes -> top only:\n" + "\n".join(upward)
