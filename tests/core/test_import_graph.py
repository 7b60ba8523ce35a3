"""The package's import graph has no circles: every import, function-local ones included,
points down (a module never needs, however indirectly, a module that needs it), and the
bpy-free core imports nothing above it."""
import ast
import os

from conftest import ROOT

PACKAGE = "petct_fusion"
ROOMS = ("addon", "operators", "nodes")


def package_modules() -> dict:
    """Dotted module name -> file, for the package's own code (tests, bench, scripts apart)."""
    modules = {PACKAGE: os.path.join(ROOT, "__init__.py")}
    for room in ROOMS:
        for folder, dirs, files in os.walk(os.path.join(ROOT, room)):
            dirs[:] = [d for d in dirs if d != "__pycache__"]
            for name in files:
                if name.endswith(".py"):
                    rel = os.path.relpath(os.path.join(folder, name), ROOT)[:-3].replace(os.sep, ".")
                    modules[f"{PACKAGE}.{rel.removesuffix('.__init__')}"] = os.path.join(folder, name)
    return modules


def imports_of(module: str, path: str, modules: dict) -> set:
    """The package modules `module` imports anywhere in its file."""
    is_package = path.endswith("__init__.py")
    base = module if is_package else module.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(open(path).read(), path)):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                parts = base.split(".")
                target = ".".join(parts[:len(parts) - (node.level - 1)] + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:        # `from . import x`: the submodule x where there is one
                sub = f"{target}.{alias.name}"
                found.add(sub if sub in modules else target)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
    return {m for m in found if m in modules and m != module}


def cycles(graph: dict) -> list:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))
    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_the_import_graph_has_no_circles():
    modules = package_modules()
    graph = {m: imports_of(m, p, modules) for m, p in modules.items()}
    assert sum(len(v) for v in graph.values()) > 80, "the graph was read"
    assert cycles(graph) == []


def test_the_core_imports_nothing_above_it():
    modules = package_modules()
    core = f"{PACKAGE}.addon.core"
    for m, p in modules.items():
        if m.startswith(core):
            above = {i for i in imports_of(m, p, modules) if not i.startswith(core) and i != PACKAGE}
            assert above == set(), (m, above)


def test_every_relative_import_names_a_module_of_the_package():
    """A relative import that names no module (a function-local `from .x import y` left behind
    when its module moved into a package) fails only when that function runs: find it here."""
    modules = package_modules()
    unresolved = []
    for module, path in modules.items():
        base = module if path.endswith("__init__.py") else module.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(open(path).read(), path)):
            if isinstance(node, ast.ImportFrom) and node.level:
                parts = base.split(".")
                target = ".".join(parts[:len(parts) - (node.level - 1)] + ([node.module] if node.module else []))
                named = [f"{target}.{a.name}" for a in node.names]
                if target not in modules and not any(n in modules for n in named):
                    unresolved.append(f"{os.path.relpath(path, ROOT)}:{node.lineno} {target}")
    assert unresolved == []


# The rooms of the package from the bottom floor up: a module imports only from its own room
# or a lower one (docs/architecture.md says what each holds).
FLOORS = (("addon.core",), ("addon.host", "addon.state"), ("nodes",), ("addon.scene",), ("addon.render",),
          ("addon.ui",), ("addon.commands",), ("operators",), ("addon.registration",),
          ("addon.batch", "addon.cli"))
ENTRY = ("", "__main__", "addon")          # the package's and addon's __init__, the entry point: on top


def floor_of(module: str) -> int:
    rest = module.removeprefix(PACKAGE).removeprefix(".")
    for level, rooms in enumerate(FLOORS):
        if any(rest == r or rest.startswith(r + ".") for r in rooms):
            return level
    assert rest in ENTRY, f"{module} is in no room of FLOORS: give it one"
    return len(FLOORS)


def test_every_import_points_down_the_rooms():
    modules = package_modules()
    upward = [f"{m} -> {i}" for m, p in modules.items() for i in imports_of(m, p, modules)
              if floor_of(i) > floor_of(m)]
    assert upward == []


def test_a_circle_is_found():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
