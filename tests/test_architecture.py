"""The core's house plan (docs/architecture.md): which package may import which.

Read from the source with ``ast``: every ``import`` statement in every file of the package, as a graph
of the imports drawn from the code would have it (issue 54): at a module's top, inside a function, and
under ``if TYPE_CHECKING:`` too (an annotation's import is a dependency: it is how the last circles hid),
each package's ``__init__`` a module of its own, and ``from marineformer.pkg import x`` an import of
``marineformer.pkg`` (it runs that ``__init__``) besides ``marineformer.pkg.x`` when ``x`` is a module.
The packages stand in layers; a module may import its own package and the layers below it, never one
above, no module imports itself back through others, and a private name (``_x``) is used only in the
module that defines it.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "src" / "marineformer"

# low to high: a module may import only its own unit and the units of lower layers
LAYERS: list[set[str]] = [
    {"errors"},
    {"config", "spaces", "protocols", "devices", "recipes"},
    {"sim", "nn", "contract"},
    {"mapping"},
    {"baselines"},
    {"algos"},
    {"policies"},
    {"evaluation"},
    {"train"},
    {"cli", "sb3", "__init__", "__main__"},
]
TOP_LEVEL_MODULES = {
    "__init__", "__main__", "cli", "config", "spaces", "protocols", "errors", "recipes", "devices", "sb3"
}  # fmt: skip
# imports that run up a layer, each for a stated reason (docs/architecture.md); at most two
UPWARD_ALLOWED: set[tuple[str, str]] = {
    # the envs add the episode's maps to their observations (SensorConfig.memory; the maps are built on sim/)
    ("marineformer.sim.vector_env", "marineformer.mapping.features"),
}


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        parts = p.relative_to(PKG.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


MODULES = _modules()


def _resolve(name: str) -> str:
    while name not in MODULES:
        name = name.rpartition(".")[0]
    return name


def _absolute(path: Path, node: ast.ImportFrom) -> str | None:
    """The module an ``import from`` names, a relative one (``from . import x``) made absolute."""
    if not node.level:
        return node.module
    parts = path.relative_to(PKG.parent).with_suffix("").parts
    base = parts[: len(parts) - node.level]
    return ".".join([*base, *([node.module] if node.module else [])])


def _imports(path: Path) -> list[tuple[str, str | None]]:
    """(module imported, name taken from it or None) for each import of marineformer code in ``path``:
    every statement, wherever it stands (``if TYPE_CHECKING:`` blocks and functions included)."""
    tree = ast.parse(path.read_text())
    out: list[tuple[str, str | None]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            module = _absolute(path, node)
            if not module or module.split(".")[0] != "marineformer":
                continue
            package = _resolve(module)
            for alias in node.names:
                sub = f"{module}.{alias.name}"
                if sub in MODULES:  # a module: it and its package's __init__, which runs first
                    out += [(package, None), (sub, None)]
                else:
                    out.append((package, alias.name))
        elif isinstance(node, ast.Import):
            out += [(_resolve(a.name), None) for a in node.names if a.name.split(".")[0] == "marineformer"]
    return out


EDGES = {m: {t for t, _ in _imports(p) if t != m} for m, p in MODULES.items()}


def unit(module: str) -> str:
    """The package (or top-level module) a module belongs to: marineformer.sim.world -> sim."""
    parts = module.split(".")
    return "__init__" if len(parts) == 1 else parts[1]


def layer(u: str) -> int:
    return next(i for i, units in enumerate(LAYERS) if u in units)


def test_every_package_and_top_level_module_has_a_layer():
    units = {unit(m) for m in MODULES}
    assert units == set().union(*LAYERS), "a package or top-level module without a layer, or a layer of none"
    top = {p.stem for p in PKG.glob("*.py")}
    assert top == TOP_LEVEL_MODULES, f"top-level modules changed: {sorted(top ^ TOP_LEVEL_MODULES)}"


def test_no_import_runs_up_a_layer_beyond_the_stated_exceptions():
    upward = {
        (a, b) for a, targets in EDGES.items() for b in targets if layer(unit(b)) > layer(unit(a))
    }  # fmt: skip
    assert upward <= UPWARD_ALLOWED and len(UPWARD_ALLOWED) <= 2, sorted(upward - UPWARD_ALLOWED)


def test_no_import_circle():
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(EDGES[v]):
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
                circles.append(sorted(comp))

    for m in sorted(MODULES):
        if m not in index:
            visit(m)
    assert circles == []


def test_a_private_name_is_used_only_in_its_own_module():
    used = defaultdict(list)
    for m, p in MODULES.items():
        for target, name in _imports(p):
            if name and name.startswith("_") and not name.startswith("__") and target != m:
                used[m].append(f"{target}.{name}")
    assert dict(used) == {}


def test_the_rule_sees_an_import_that_runs_up(tmp_path):
    """The checks read real imports: a module of sim/ importing the trainers would be caught."""
    src = "from marineformer.train.ppo import train\nimport marineformer.sim.world\n"
    (tmp_path / "m.py").write_text(src)
    got = [t for t, _ in _imports(tmp_path / "m.py")]
    assert got == ["marineformer.train.ppo", "marineformer.sim.world"]
    assert layer(unit(got[0])) > layer(unit("marineformer.sim.env"))


def test_the_rule_sees_annotation_imports_and_a_packages_init(tmp_path):
    """The imports that hid the last two circles count: one under ``if TYPE_CHECKING:`` (the MPC took
    ``BatchPolicy`` from the registry so), one inside a function, and ``from marineformer.pkg import
    module``, which runs ``marineformer/pkg/__init__.py`` first (the registry imported the MPC so)."""
    src = (
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from marineformer.policies.registry import make_policy\n"
        "def f():\n    from marineformer.sim import env\n"
    )
    (tmp_path / "m.py").write_text(src)
    got = _imports(tmp_path / "m.py")
    assert got == [
        ("marineformer.policies.registry", "make_policy"),
        ("marineformer.sim", None),
        ("marineformer.sim.env", None),
    ]
    relative = ast.parse("from .env import MarineNavEnv\nfrom .. import config").body
    assert [_absolute(PKG / "sim" / "render.py", n) for n in relative] == [
        "marineformer.sim.env",
        "marineformer",
    ]
