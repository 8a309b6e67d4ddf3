"""The import graph of ``midas/``: no cycle between modules, and no module imports a layer above its own.

The graph is read from the source (``ast``; nothing is imported), with an edge A -> B for each of:

- an ``import``/``from ... import`` of a midas module anywhere in A: at module level, and inside functions, methods
  and ``if``/``try`` blocks too, since a lazy import is the same dependency at run time; deferring it only hides a
  cycle or an upward reference until the function runs;
- the package ``__init__`` of B's packages, which Python runs before B (``from midas.envs.tasks import ...`` runs
  ``midas/envs/__init__.py``), unless A is inside that package already;
- a by-name reference: a string ``"midas.module:attribute"`` (a registry entry resolved with ``importlib``, as
  ``policies.loading.LOADERS`` and the gymnasium ids do), because resolving it imports the module.

The layers, bottom to top (docs/architecture.md, "Layers"); a module may import its own layer and those below:
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "midas"

LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("foundation", ("midas", "midas.errors", "midas.io", "midas.config", "midas.provenance", "midas.locks",
                    "midas.checkpoint", "midas.runs", "midas.stats")),
    ("substrate", ("midas.envs", "midas.data", "midas.rl")),
    ("harness", ("midas.evaluation", "midas.flow_training")),
    ("policies", ("midas.policies", "midas.inputs")),
    ("algos", ("midas.algos",)),
    ("entry points", ("midas.commands", "midas.backends", "midas.bench", "midas.cli", "midas.worker")),
]
"""Each layer's modules and packages (a package stands for all its modules)."""

UPWARD_BY_NAME = {
    ("midas.policies.loading", "midas.algos.stage2_policy"):
        "a Stage II policy is the agents' actor on pi_base^K, built above the registry that loads every policy folder"
        " (midas eval --policy takes any run folder); LOADERS names its loader, imported only when such a folder is"
        " loaded",
}
"""The by-name references allowed to point upward (and left out of the cycle check, since the module they name is
imported only when the registry resolves it), with the reason for each."""

__doc__ += "".join(f"\n    {i}. {name}: {', '.join(members)}" for i, (name, members) in enumerate(LAYERS))


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(path): path for path in sorted(ROOT.rglob("*.py"))}


def packages(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def imports(name: str) -> dict[str, str]:
    """The midas modules ``name`` depends on, each with how (``import``, ``lazy import``, ``package`` or
    ``by name``)."""
    tree = ast.parse(MODULES[name].read_text(), str(MODULES[name]))
    found: dict[str, str] = {}
    is_package = MODULES[name].name == "__init__.py"

    def add(target: str, how: str) -> None:
        if target in MODULES and target != name:
            found.setdefault(target, how)
            for package in packages(target):  # its packages' __init__, unless name is inside the package already
                if package != name and not (name + ".").startswith(package + ".") and package in MODULES:
                    found.setdefault(package, "by name" if how == "by name" else "package")

    def visit(node: ast.AST, lazy: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = lazy or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            how = "lazy import" if inner else "import"
            if isinstance(child, ast.Import):
                for alias in child.names:
                    add(alias.name, how)
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:  # relative: from the module's own package
                    anchor = name.split(".") if is_package else name.split(".")[:-1]
                    base = ".".join(anchor[:len(anchor) - child.level + 1] + ([base] if base else []))
                add(base, how)
                for alias in child.names:  # ``from midas.algos import filtered_bc``: the submodule itself
                    add(f"{base}.{alias.name}", how)
            elif isinstance(child, ast.Constant) and isinstance(child.value, str) and ":" in child.value:
                module = child.value.split(":", 1)[0]
                if module.startswith("midas.") and module in MODULES:
                    add(module, "by name")
            visit(child, inner)

    visit(tree, False)
    return found


GRAPH = {name: imports(name) for name in MODULES}


def layer(name: str) -> int:
    best = None
    for index, (_, members) in enumerate(LAYERS):
        for member in members:
            if (name == member or name.startswith(member + ".")) and (best is None or len(member) > len(best[1])):
                best = (index, member)
    assert best is not None, f"{name} is in no layer: add it to LAYERS (and to docs/architecture.md)"
    return best[0]


def allowed(source: str, target: str) -> bool:
    """Whether ``source -> target`` is an allowed upward reference by name (or the package of one)."""
    return GRAPH[source][target] == "by name" and any(
        s == source and (t == target or t.startswith(target + ".")) for s, t in UPWARD_BY_NAME)


def edges(include_allowed: bool = True):
    for source, targets in GRAPH.items():
        for target, how in targets.items():
            if include_allowed or not allowed(source, target):
                yield source, target, how


def test_every_module_is_in_a_layer():
    for name in MODULES:
        layer(name)


def test_no_module_imports_a_layer_above_its_own():
    upward = [f"{s} ({LAYERS[layer(s)][0]}) -> {t} ({LAYERS[layer(t)][0]}), {how}"
              for s, t, how in edges(include_allowed=False) if layer(t) > layer(s)]
    assert not upward, "upward imports:\n" + "\n".join(upward)


def test_the_allowed_upward_references_exist_and_are_by_name():
    for source, target in UPWARD_BY_NAME:
        assert GRAPH[source].get(target) == "by name", (source, target)


def test_no_import_cycle():
    graph: dict[str, list[str]] = {name: [] for name in MODULES}
    for source, target, _ in edges(include_allowed=False):
        graph[source].append(target)
    cycles, state, stack = [], dict.fromkeys(graph, 0), []  # 0 unvisited, 1 on the stack, 2 done

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for target in sorted(graph[node]):
            if state[target] == 1:
                cycles.append(stack[stack.index(target):] + [target])
            elif state[target] == 0:
                visit(target)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if state[node] == 0:
            visit(node)
    described = [c[0] + "".join(f" -[{GRAPH[a][b]}]-> {b}" for a, b in zip(c, c[1:])) for c in cycles]
    assert not cycles, "import cycles:\n" + "\n".join(described)


def test_the_reader_sees_lazy_and_by_name_imports():
    """The parser itself: a function-level import and a registry string are edges (on the real sources)."""
    assert GRAPH["midas.cli"]["midas.algos.online"] == "lazy import"
    assert GRAPH["midas.policies.loading"]["midas.algos.stage2_policy"] == "by name"
    assert GRAPH["midas.algos.online"]["midas.envs"] == "package"


def test_above_the_env_layer_environments_come_from_the_registry():
    """Shapes and environments come from ``midas.envs.registry`` (``env_spec``, ``make_env``): nothing above the
    substrate imports a family's own module."""
    family_modules = ("midas.envs.metaworld_env", "midas.envs.gym_env")
    direct = [f"{s} -> {t}" for s, t, _ in edges() if t in family_modules and layer(s) > layer("midas.envs")]
    assert not direct, "family modules imported above the env layer:\n" + "\n".join(direct)
