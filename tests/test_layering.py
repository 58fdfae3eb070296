"""The floors of the library, checked by parsing every module's imports (``ast``).

Every ``import``/``from`` statement counts, including lazy ones inside
functions. A *room* is a subpackage (``birefjax.optics``) or a top-level module
(``birefjax.medium``). The floors, read from the code at the time this test was
written (a room may import only the rooms listed for it, plus itself):

====================  =========================================================
room                  may import (birefjax rooms)
====================  =========================================================
``_numerics``         — (jax/numpy only)
``errors``            —
``optics``            ``_numerics``, ``errors``
``medium``            ``_numerics``, ``errors``
``scatter``           ``optics``, ``medium``, ``data`` (package data), ``array_cache``, ``_numerics``, ``errors``
``array_cache``       ``cache`` (its folder and off switch; the standard library, numpy, jax)
``materials``         ``medium``, ``_numerics``, ``errors``
``geometry``          ``optics``, ``medium``, ``io``, ``runs``, ``_numerics``, ``errors``
                      — never ``render``, ``fit``, ``scene``, ``montecarlo``
====================  =========================================================

and, for the bottom floors (``_numerics``, ``errors``, ``optics``, ``medium``,
``scatter``, ``materials``), no third-party package other than jax, numpy,
equinox, optimistix, lineax and jaxtyping (the standard library is free).

Further rules:

- only ``birefjax/io/`` imports ``OpenEXR``; only ``birefjax/viz.py`` imports
  ``matplotlib`` in the library;
- no private cross-package import: a module never imports a ``_name`` or a
  ``_module`` of *another* room (``birefjax._numerics`` is the shared private
  floor and is exempt);
- no probes for the project's own functions: no ``try: … except ImportError``
  around a birefjax import (or around no import at all), no ``hasattr``/
  ``getattr(…, default)`` on a birefjax module;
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
FLOORS = {
    "_numerics": set(),
    "errors": set(),
    "_npz": {"errors"},
    "optics": {"_numerics", "errors"},
    "medium": {"_numerics", "errors"},
    "scatter": {"optics", "medium", "data", "array_cache", "_numerics", "_npz", "errors"},
    "array_cache": {"cache"},
    "materials": {"medium", "_numerics", "errors"},
    "geometry": {"optics", "medium", "io", "runs", "_numerics", "_npz", "errors"},
}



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


def _imports(path: Path):
    """``[(module, name_or_None, lineno)]`` for every import in ``path``, with
    relative imports resolved; ``from M import n`` yields ``(M, n)`` and, when
    ``M.n`` is a module, ``(M.n, None)`` too."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    here = _module_name(path).split(".")
    package = here if _is_package(path) else here[:-1]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((a.name, None, node.lineno) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod == "__future__":
                continue
            for a in node.names:
                out.append((mod, a.name, node.lineno))
                if mod.startswith("birefjax") and _module_exists(f"{mod}.{a.name}"):
                    out.append((f"{mod}.{a.name}", None, node.lineno))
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


@pytest.mark.parametrize("path", FLOORED, ids=_lib_ids(FLOORED))
def test_floors(path):
    """Each lower room imports only the rooms below it (table in the module docstring)."""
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


@pytest.mark.parametrize("room", ["optics", "scatter", "materials", "medium", "geometry", "montecarlo"])
def test_lower_rooms_load_no_heavy_optional_packages(room):
    """Importing a lower room in a fresh interpreter loads no plotting, EXR or colour-science code."""
    code = (
        f"import sys, birefjax.{room}\n"
        "bad = sorted({m.split('.')[0] for m in sys.modules} & {'matplotlib', 'OpenEXR', 'colour'})\n"
        "print(','.join(bad))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "", f"birefjax.{room} loads {res.stdout.strip()}"
