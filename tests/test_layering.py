"""The floors of the library, checked by parsing every module's imports (``ast``).

Every ``import``/``from`` statement counts, including lazy ones inside
functions (``ast.walk`` visits every node). A *room* is a top-level
subpackage (``birefjax.optics``; its own subpackages, e.g.
``birefjax.scatter.tables``, are the same room) or a top-level module
(``birefjax.medium``). Every room has a floor: the rooms it may import
(besides itself). Reading down the table, a room imports only rooms above
it in the table, so the floors are a strict order (checked):

====================  =========================================================
room                  may import (birefjax rooms)
====================  =========================================================
``errors``            — (standard library only)
``atomic``            — (standard library only: temp file + rename)
``provenance``        — (standard library; JAX only inside ``jax_environment``)
``config``            ``errors`` (standard library; tomli_w inside ``dumps_toml``)
``experiment``        ``config``, ``errors`` (the CLI ↔ experiment contract)
``cache``             ``atomic`` (standard library at load; JAX when used)
``timing``            ``cache``
``parallel``          ``errors`` (standard library at load; JAX when used)
``_numerics``         — (jax/numpy only)
``_npz``              ``errors``
``color``             — (jax, numpy; colour-science lazily)
``optics``            ``_numerics``, ``errors``
``medium``            ``_numerics``, ``errors``
``materials``         ``medium``, ``_numerics``, ``errors``
``array_cache``       ``cache``, ``atomic``
``io``                ``color``, ``atomic``, ``errors``
``scatter``           ``optics``, ``medium``, ``array_cache``, ``_numerics``, ``_npz``, ``errors``
``geometry``          ``optics``, ``medium``, ``atomic``, ``_numerics``, ``_npz``, ``errors``
``montecarlo``        ``scatter``, ``geometry``, ``optics``, ``medium``, ``parallel``,
                      ``provenance``, ``atomic``, ``_numerics``, ``_npz``, ``errors``
``render``            ``scatter``, ``geometry``, ``materials``, ``optics``, ``medium``,
                      ``color``, ``io``, ``parallel``, ``cache``, ``timing``, ``_numerics``, ``errors``
``fit``               ``render``, ``scatter``, ``optics``, ``medium``, ``io``, ``config``,
                      ``parallel``, ``atomic``, ``_numerics``, ``errors``
``extremes``          ``render``, ``scatter``, ``geometry``, ``optics``, ``medium``,
                      ``timing``, ``_numerics``, ``errors``
``scene``             ``fit``, ``render``, ``scatter``, ``geometry``, ``materials``, ``optics``,
                      ``medium``, ``color``, ``config``, ``cache``, ``timing``, ``_numerics``, ``errors``
``runs``              ``atomic``, ``provenance``, ``timing``, ``cache``, ``config``, ``errors``
``viz``               ``atomic`` (the one room importing matplotlib)
``export``            ``scene``, ``config``, ``io``, ``errors``
``cli``               every room (the top floor: the command and its preflight)
====================  =========================================================

So the physics (optics … scene) never imports the run machinery (``runs``,
``experiment``, ``cli``), and what the library needs of it lives on a
bottom floor: atomic writes (``atomic``), provenance (``provenance``), the
compile caches (``cache``) and stage timings (``timing``). A new room fails
:func:`test_every_room_has_a_floor` until it is given one here.

Third-party packages: the bottom physics rooms (``_numerics``, ``_npz``,
``errors``, ``optics``, ``medium``, ``scatter``, ``materials``) import none
other than jax, numpy, equinox, optimistix, lineax and jaxtyping; the rooms
of the run machinery's bottom (``errors``, ``atomic``, ``provenance``,
``config``, ``experiment``, ``cache``, ``timing``, ``parallel``) import only
the standard library at module level (and load no JAX, numpy or colour,
checked in a fresh interpreter); ``birefjax/scene/sections.py`` is a pure
schema: standard library and ``birefjax.config``/``errors`` only, anywhere
in the file.

No import circles (:func:`test_no_import_cycles`): the graph whose nodes
are the modules of ``birefjax/`` and whose edges are their imports
(module-level or in functions) has no cycle. An edge runs from a module to
each module it names: ``import birefjax.a.b`` and ``from birefjax.a import
b`` (``b`` a module) → ``birefjax.a.b``; ``from birefjax.a import name``
(``name`` not a module) → ``birefjax.a``, the package's ``__init__``. The
parent packages Python runs first are not edges: a package's ``__init__``
importing its own submodules is its table of contents, not a circle, unless a
submodule takes names from that ``__init__`` back (``from . import name``,
``from birefjax.scene import x`` inside ``scene/``). Imports under
``if TYPE_CHECKING:`` (annotations only, never run) are not edges either;
the floors still count them.

Further rules:

- only ``birefjax/io/`` imports ``OpenEXR``; only ``birefjax/viz.py`` imports
  ``matplotlib`` in the library;
- no private cross-package import: a module never imports a ``_name`` or a
  ``_module`` of *another* room (``birefjax._numerics`` and ``birefjax._npz``
  are the shared private floors and are exempt); experiments import no
  private name of birefjax at all;
- no probes for the project's own functions: no ``try: … except ImportError``
  around a birefjax import (or around no import at all), no ``hasattr``/
  ``getattr(…, default)`` on a birefjax module; the CLI reads an experiment
  only through its checked :class:`birefjax.experiment.ExperimentSpec`;
- experiments import no experiment (no ``import _x``/``from _x``, no
  ``import experiments``, no import of a sibling script).

``import birefjax.optics`` (and the other lower rooms) in a fresh interpreter
must not load matplotlib, OpenEXR or colour.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "birefjax"
EXPERIMENTS = ROOT / "experiments"

ALLOWED_THIRD_PARTY = {"jax", "jaxlib", "numpy", "equinox", "optimistix", "lineax", "jaxtyping"}
BOTTOM_ROOMS = {"_numerics", "_npz", "errors", "optics", "medium", "scatter", "materials"}
# Rooms that import only the standard library at module level (JAX or
# numpy, where they need them, inside the functions that do).
STDLIB_AT_LOAD = {"errors", "atomic", "provenance", "config", "experiment", "cache", "timing", "parallel"}
# In table order: a room may import only rooms listed before it (checked).
FLOORS = {
    "errors": set(),
    "atomic": set(),
    "provenance": set(),
    "config": {"errors"},
    "experiment": {"config", "errors"},
    "cache": {"atomic"},
    "timing": {"cache"},
    "parallel": {"errors"},
    "_numerics": set(),
    "_npz": {"errors"},
    "color": set(),
    "optics": {"_numerics", "errors"},
    "medium": {"_numerics", "errors"},
    "materials": {"medium", "_numerics", "errors"},
    "array_cache": {"cache", "atomic"},
    "io": {"color", "atomic", "errors"},
    "scatter": {"optics", "medium", "array_cache", "_numerics", "_npz", "errors"},
    "geometry": {"optics", "medium", "atomic", "_numerics", "_npz", "errors"},
    "montecarlo": {"scatter", "geometry", "optics", "medium", "parallel", "provenance", "atomic",
                   "_numerics", "_npz", "errors"},
    "render": {"scatter", "geometry", "materials", "optics", "medium", "color", "io", "parallel", "cache",
               "timing", "_numerics", "errors"},
    "fit": {"render", "scatter", "optics", "medium", "io", "config", "parallel", "atomic", "_numerics", "errors"},
    "extremes": {"render", "scatter", "geometry", "optics", "medium", "timing", "_numerics", "errors"},
    "scene": {"fit", "render", "scatter", "geometry", "materials", "optics", "medium", "color", "config", "cache",
              "timing", "_numerics", "errors"},
    "runs": {"atomic", "provenance", "timing", "cache", "config", "errors"},
    "viz": {"atomic"},
    "export": {"scene", "config", "io", "errors"},
}
FLOORS["cli"] = set(FLOORS)  # the top floor: the command may use every room
# Import circles known and about to be removed by another change (none now;
# scatter.tabulated* was one until scatter/tables/). Remove an entry when its
# circle is gone: test_pending_cycles_still_exist fails then.
PENDING_CYCLES: set[frozenset] = set()


def _library_files():
    return sorted(PKG.rglob("*.py"))


def _experiment_files():
    return sorted(EXPERIMENTS.glob("*.py"))


def _rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def _module_exists(dotted: str) -> bool:
    p = ROOT.joinpath(*dotted.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _type_checking_imports(tree) -> set[int]:
    """ids of the import nodes inside ``if TYPE_CHECKING:`` blocks (never run)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            out.update(id(n) for b in node.body for n in ast.walk(b) if isinstance(n, ast.Import | ast.ImportFrom))
    return out


def _import_statements(path: Path, *, executed_only: bool = False):
    """``[(module, names or None, lineno)]``: every ``import M`` (names None)
    and ``from M import names`` in ``path`` (anywhere: ``ast.walk``), relative
    imports resolved, ``__future__`` left out; ``executed_only``: without the
    ``if TYPE_CHECKING:`` ones (annotations only, never imported at run time)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    skip = _type_checking_imports(tree) if executed_only else set()
    here = _module_name(path).split(".")
    package = here if _is_package(path) else here[:-1]
    out = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out.extend((a.name, None, node.lineno) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod != "__future__":
                out.append((mod, [a.name for a in node.names], node.lineno))
    return out


def _imports(path: Path):
    """``[(module, name_or_None, lineno)]`` for every import in ``path``, with
    relative imports resolved; ``from M import n`` yields ``(M, n)`` and, when
    ``M.n`` is a module, ``(M.n, None)`` too."""
    out = []
    for mod, names, line in _import_statements(path):
        for n in names or [None]:
            out.append((mod, n, line))
            if n is not None and mod.startswith("birefjax") and _module_exists(f"{mod}.{n}"):
                out.append((f"{mod}.{n}", None, line))
    return out


def _room(dotted: str) -> str | None:
    """``birefjax.optics.uniaxial`` → ``optics``; ``birefjax`` → None."""
    parts = dotted.split(".")
    if parts[0] != "birefjax" or len(parts) < 2:
        return None
    return parts[1]


def _top(dotted: str) -> str:
    return dotted.split(".")[0]


def _lib_ids(files):
    return [_rel(f) for f in files]


LIB = _library_files()
FLOORED = [f for f in LIB if _room(_module_name(f)) in FLOORS]


def _rooms() -> set[str]:
    """The rooms of ``birefjax/``: top-level modules and subpackages."""
    mods = {p.stem for p in PKG.glob("*.py") if p.name != "__init__.py"}
    pkgs = {p.parent.name for p in PKG.glob("*/__init__.py")}
    return mods | pkgs


def test_every_room_has_a_floor():
    """Every room of birefjax/ is in the floors table, and the table names no room that is gone."""
    rooms = _rooms()
    missing = sorted(rooms - set(FLOORS))
    stale = sorted(set(FLOORS) - rooms)
    assert not missing, f"rooms without a floor (add them to FLOORS and the table): {missing}"
    assert not stale, f"floors of rooms that no longer exist: {stale}"


def test_floors_are_a_strict_order():
    """Each room's floor lists only rooms listed before it, so no two rooms may import each other."""
    seen, bad = set(), []
    for room, below in FLOORS.items():
        if not below <= seen:
            bad.append(f"{room} may import {sorted(below - seen)}, listed after it")
        seen.add(room)
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("path", FLOORED, ids=_lib_ids(FLOORED))
def test_floors(path):
    """Each room imports only the rooms of its floor (table in the module docstring)."""
    room = _room(_module_name(path))
    bad = []
    for mod, _, line in _imports(path):
        other = _room(mod)
        if other is not None and other != room and other not in FLOORS[room]:
            bad.append(f"{_rel(path)}:{line} imports {mod}")
        top = _top(mod)
        if (
            room in BOTTOM_ROOMS
            and top != "birefjax"
            and top not in sys.stdlib_module_names
            and top not in ALLOWED_THIRD_PARTY
        ):
            bad.append(f"{_rel(path)}:{line} imports third-party {mod}")
    assert not bad, "\n".join(bad)


def _module_level_imports(path: Path):
    """Top-level names of the modules imported when ``path`` is loaded: every
    import outside function bodies (class bodies and module-level ``if``/
    ``try`` blocks run at import)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out = []

    def visit(node):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
                continue
            if isinstance(child, ast.Import):
                out.extend((a.name, child.lineno) for a in child.names)
            elif isinstance(child, ast.ImportFrom) and not child.level and child.module != "__future__":
                out.append((child.module or "", child.lineno))
            visit(child)

    visit(tree)
    return out


STDLIB_FILES = [f for f in LIB if _room(_module_name(f)) in STDLIB_AT_LOAD]


@pytest.mark.parametrize("path", STDLIB_FILES, ids=_lib_ids(STDLIB_FILES))
def test_run_machinery_bottom_imports_only_the_standard_library_at_load(path):
    """errors, atomic, provenance, config, experiment, cache, timing, parallel: stdlib at module level."""
    bad = [f"{_rel(path)}:{line} imports {mod} at module level"
           for mod, line in _module_level_imports(path)
           if _top(mod) not in sys.stdlib_module_names and _top(mod) != "birefjax"]
    assert not bad, "\n".join(bad)


def test_scene_sections_is_a_pure_schema():
    """birefjax/scene/sections.py imports the standard library and birefjax.config/errors only (anywhere)."""
    path = PKG / "scene" / "sections.py"
    bad = []
    for mod, _, line in _imports(path):
        if _top(mod) == "birefjax":
            if mod not in ("birefjax.config", "birefjax.errors"):
                bad.append(f"{_rel(path)}:{line} imports {mod}")
        elif _top(mod) not in sys.stdlib_module_names:
            bad.append(f"{_rel(path)}:{line} imports third-party {mod}")
    assert not bad, "\n".join(bad)


def _import_edges(path: Path):
    """``[(module, lineno)]``: the birefjax modules ``path`` names in its
    imports, as the cycle rule of the module docstring reads them."""
    out = []
    for mod, names, line in _import_statements(path, executed_only=True):
        if _top(mod) != "birefjax":
            continue
        for n in names or [None]:
            sub = f"{mod}.{n}"
            out.append((sub if n is not None and _module_exists(sub) else mod, line))
    return out


def _import_graph(files):
    graph, where = {}, {}
    for f in files:
        m = _module_name(f)
        graph.setdefault(m, set())
        for target, line in _import_edges(f):
            if target != m:
                graph[m].add(target)
                where.setdefault((m, target), f"{_rel(f)}:{line}")
    return graph, where


def _cycles(graph) -> list[frozenset]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, on, stack, out = {}, {}, set(), [], []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph.get(root, ()))))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = set()
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.add(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(frozenset(comp))
    return out


def _describe(comp, graph, where) -> str:
    edges = [f"  {a} -> {b} ({where[(a, b)]})" for a in sorted(comp) for b in sorted(graph[a]) if b in comp]
    return "import circle:\n" + "\n".join(edges)


def test_no_import_cycles():
    """The module import graph of birefjax/ (module-level and in-function imports) has no circle."""
    graph, where = _import_graph(LIB)
    found = [c for c in _cycles(graph) if c not in PENDING_CYCLES]
    assert not found, "\n".join(_describe(c, graph, where) for c in found)


def test_pending_cycles_still_exist():
    """An entry of PENDING_CYCLES whose circle is gone must be removed from the list."""
    graph, _ = _import_graph(LIB)
    gone = [sorted(c) for c in PENDING_CYCLES if c not in set(_cycles(graph))]
    assert not gone, f"these circles are gone: remove them from PENDING_CYCLES: {gone}"


def test_cycle_detector_finds_a_cycle(tmp_path):
    """The cycle rule is live: a submodule taking a name from its package's
    __init__ that imports it back is a circle; the __init__ importing its
    submodules alone is not; an in-function import counts; a TYPE_CHECKING one does not."""
    pkg = tmp_path / "birefjax" / "room"
    pkg.mkdir(parents=True)
    (tmp_path / "birefjax" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("from .a import f as f\nfrom .b import g as g\n")
    (pkg / "a.py").write_text("def f():\n    from . import g\n    return g\n")
    (pkg / "b.py").write_text("from .c import h\ndef g():\n    return h\n")
    (pkg / "c.py").write_text("def h():\n    from .b import g\n    return g\n")
    (pkg / "d.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .e import E\nD = 1\n")
    (pkg / "e.py").write_text("from .d import D\nE = D\n")
    global ROOT
    old, ROOT = ROOT, tmp_path
    try:
        graph, _ = _import_graph(sorted((tmp_path / "birefjax").rglob("*.py")))
        found = set(_cycles(graph))
    finally:
        ROOT = old
    assert found == {frozenset({"birefjax.room", "birefjax.room.a"}),
                     frozenset({"birefjax.room.b", "birefjax.room.c"})}, found


def test_cli_reads_experiments_through_their_spec():
    """birefjax/cli.py never probes an experiment module (hasattr/getattr on it):
    experiments are checked once against birefjax.experiment's contract."""
    path = PKG / "cli.py"
    tree = ast.parse(path.read_text(encoding="utf-8"))
    bad = [f"cli.py:{n.lineno} {n.func.id}({ast.unparse(n.args[0])}, ...)"
           for n in ast.walk(tree)
           if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id in {"hasattr", "getattr"}
           and n.args and isinstance(n.args[0], ast.Name) and n.args[0].id in {"mod", "module", "spec", "experiment"}]
    assert not bad, "\n".join(bad)


def test_openexr_and_matplotlib_only_in_their_rooms():
    """OpenEXR only under birefjax/io/, matplotlib only in birefjax/viz.py."""
    bad = []
    for path in LIB:
        rel = _rel(path)
        for mod, _, line in _imports(path):
            top = _top(mod)
            if top == "OpenEXR" and not rel.startswith("birefjax/io/"):
                bad.append(f"{rel}:{line} imports OpenEXR")
            if top == "matplotlib" and rel != "birefjax/viz.py":
                bad.append(f"{rel}:{line} imports matplotlib")
    assert not bad, "\n".join(bad)


def test_no_private_cross_package_imports():
    """No ``from ..other import _name`` and no ``birefjax.other._module`` from outside ``other``."""
    bad = []
    for path in LIB:
        room = _room(_module_name(path))
        for mod, name, line in _imports(path):
            other = _room(mod)
            if other is None or other == room or other in ("_numerics", "_npz"):  # the package's shared helpers
                continue
            private_name = name is not None and name.startswith("_") and not name.startswith("__")
            private_mod = any(p.startswith("_") for p in mod.split(".")[1:])
            if private_name or private_mod:
                bad.append(f"{_rel(path)}:{line} imports {mod}{'.' + name if name else ''}")
    assert not bad, "\n".join(bad)


def _probes(path: Path) -> list[str]:
    """``try: <birefjax import or no import> except ImportError`` blocks and
    ``hasattr``/``getattr(…, default)`` on names bound to birefjax modules."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    rel = _rel(path)
    own = set()  # local names bound to birefjax modules
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("birefjax"):
                    own.add(a.asname or a.name.split(".")[0])
        elif isinstance(node, ast.ImportFrom):
            is_own = node.level > 0 or (node.module or "").startswith("birefjax")
            if is_own:
                own.update(a.asname or a.name for a in node.names)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Try):
            caught = set()
            for h in node.handlers:
                types = h.type.elts if isinstance(h.type, ast.Tuple) else [h.type]
                caught |= {t.id for t in types if isinstance(t, ast.Name)}
            if caught & {"ImportError", "ModuleNotFoundError"}:
                mods = [
                    (n.level, n.module or "") if isinstance(n, ast.ImportFrom) else (0, a.name)
                    for b in node.body
                    for n in ast.walk(b)
                    if isinstance(n, (ast.Import, ast.ImportFrom))
                    for a in (n.names if isinstance(n, ast.Import) else [None])
                ]
                foreign = [m for lvl, m in mods if lvl == 0 and not m.startswith("birefjax")]
                if not foreign:
                    out.append(f"{rel}:{node.lineno} catches ImportError around the project's own code")
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            f = node.func.id
            if f in {"hasattr", "getattr"} and node.args and isinstance(node.args[0], ast.Name):
                if node.args[0].id in own and (f == "hasattr" or len(node.args) == 3):
                    out.append(f"{rel}:{node.lineno} {f}({node.args[0].id}, ...) probes the project's own module")
    return out


def _params(kind, files):
    return [pytest.param(f, id=_rel(f)) for f in files]


@pytest.mark.parametrize("path", _params("probe", LIB + _experiment_files()))
def test_no_probes_for_own_functions(path):
    """The project's own functions are imported, never probed for."""
    found = _probes(path)
    assert not found, "\n".join(found)


@pytest.mark.parametrize("path", _params("experiment", _experiment_files()))
def test_experiments_import_no_experiment(path):
    """An experiment imports only birefjax (and outside packages), never another experiment."""
    siblings = {f.stem for f in _experiment_files()}
    bad = []
    for mod, _, line in _imports(path):
        top = _top(mod)
        if top.startswith("_") or top == "experiments" or top in siblings:
            bad.append(f"{_rel(path)}:{line} imports {mod}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("path", _params("experiment", _experiment_files()))
def test_experiments_import_no_private_name(path):
    """An experiment uses birefjax's public names only: no ``_name``, no ``birefjax.x._module``."""
    bad = []
    for mod, name, line in _imports(path):
        if _top(mod) != "birefjax":
            continue
        private_name = name is not None and name.startswith("_") and not name.startswith("__")
        if private_name or any(p.startswith("_") for p in mod.split(".")[1:]):
            bad.append(f"{_rel(path)}:{line} imports {mod}{'.' + name if name else ''}")
    assert not bad, "\n".join(bad)


def test_probe_detector_finds_a_probe(tmp_path):
    """The probe detector is live: it flags the two patterns it is meant to."""
    src = tmp_path / "birefjax" / "x.py"
    src.parent.mkdir()
    src.write_text(
        "from birefjax import scatter\n"
        "def f():\n"
        "    try:\n"
        "        from .optics import fresnel_split\n"
        "    except ImportError:\n"
        "        return None\n"
        "    return hasattr(scatter, 'profile')\n"
    )
    global ROOT
    old, ROOT = ROOT, tmp_path
    try:
        found = _probes(src)
    finally:
        ROOT = old
    assert len(found) == 2, found


def _loaded_in_fresh_interpreter(room: str, packages: set[str]) -> str:
    """Which of ``packages`` ``import birefjax.<room>`` loads in a fresh interpreter (comma-separated)."""
    code = (
        f"import sys, birefjax.{room}\n"
        f"bad = sorted({{m.split('.')[0] for m in sys.modules}} & set({sorted(packages)!r}))\n"
        "print(','.join(bad))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert res.returncode == 0, res.stderr
    return res.stdout.strip()


@pytest.mark.parametrize("room", sorted(STDLIB_AT_LOAD))
def test_run_machinery_bottom_loads_no_numerics(room):
    """Importing a room of the run machinery's bottom loads no JAX, numpy or colour."""
    found = _loaded_in_fresh_interpreter(room, {"jax", "numpy", "equinox", "colour", "matplotlib"})
    assert found == "", f"birefjax.{room} loads {found}"


@pytest.mark.parametrize("room", ["optics", "scatter", "materials", "medium", "geometry", "montecarlo"])
def test_lower_rooms_load_no_heavy_optional_packages(room):
    """Importing a lower room in a fresh interpreter loads no plotting, EXR or colour-science code."""
    found = _loaded_in_fresh_interpreter(room, {"matplotlib", "OpenEXR", "colour"})
    assert found == "", f"birefjax.{room} loads {found}"


def test_imports_include_function_level_ones(tmp_path):
    """_imports (the floors' reader) sees imports inside functions and methods too."""
    src = tmp_path / "birefjax" / "x.py"
    src.parent.mkdir()
    src.write_text("import os\nclass A:\n    def m(self):\n        from birefjax.runs import RunContext\n"
                   "def f():\n    def g():\n        import birefjax.cli\n")
    global ROOT
    old, ROOT = ROOT, tmp_path
    try:
        mods = {m for m, _, _ in _imports(src)}
    finally:
        ROOT = old
    assert {"os", "birefjax.runs", "birefjax.cli"} <= mods
