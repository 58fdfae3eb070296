"""The profile tables are one room whose modules import one way.

``birefjax/scatter/tables/`` is read with ``ast`` (every import, those inside
functions included): each module imports only the modules listed *before* it
in :data:`LAYERS` (so there is no circle), and no private name (``_x``) crosses
a file of the package, nor leaves it for the library, the experiments or the
tests.
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
PKG = ROOT / "birefjax" / "scatter" / "tables"
# bottom to top: format ← grid ← bins ← single_part ← exact; cubic (generic) ← interp
# ← evaluate ← radial, noise ← inverse; slab_pair (finite thickness: format, grid, bins); oblique (oblique beams:
# format, grid, bins, interp) ← __init__ (public names, registration)
LAYERS = ("format", "grid", "bins", "single_part", "exact", "cubic", "interp", "evaluate", "radial", "noise", "inverse",
          "slab_pair", "oblique", "__init__")
PREFIX = "birefjax.scatter.tables"


def _imports(path: Path):
    """[(absolute module, imported name or None)] of every import in ``path``."""
    here = ["birefjax", "scatter", "tables"] if path.parent == PKG else None
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.extend((a.name, None) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                if here is None:  # a relative import outside the package cannot reach it
                    continue
                base = here[: len(here) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.extend((mod, a.name) for a in node.names)
    return out


def _sibling(mod, name):
    """The package module that ``from mod import name`` reaches, or None."""
    if mod == PREFIX and name in LAYERS:
        return name
    if mod.startswith(PREFIX + "."):
        return mod[len(PREFIX) + 1:].split(".")[0]
    return None


def test_every_module_is_listed():
    assert sorted(p.stem for p in PKG.glob("*.py")) == sorted(LAYERS)


def test_imports_run_one_way_and_keep_private_names_at_home():
    bad = []
    for path in sorted(PKG.glob("*.py")):
        rank = LAYERS.index(path.stem)
        for mod, name in _imports(path):
            other = _sibling(mod, name)
            if other is None:
                continue
            if LAYERS.index(other) >= rank:
                bad.append(f"{path.name} imports {other} (not below it)")
            if name is not None and name.startswith("_"):
                bad.append(f"{path.name} imports the private {other}.{name}")
    assert not bad, "\n".join(bad)


def test_no_private_name_of_the_tables_outside():
    files = [p for d in ("birefjax", "experiments", "tests") for p in (ROOT / d).rglob("*.py") if PKG not in p.parents]
    bad = [f"{p.relative_to(ROOT)}: {mod}.{name}" for p in files for mod, name in _imports(p)
           if mod.startswith(PREFIX) and ((name or "").startswith("_") or any(s.startswith("_") for s in mod.split(".")))]
    assert not bad, "\n".join(bad)
