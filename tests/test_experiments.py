"""The experiments are thin scripts over the library.

- Each ``experiments/*.py`` imports only ``birefjax``, numpy, jax,
  matplotlib, colour and the standard library: never another experiment
  nor a helper module of experiments/ (what two experiments share is a
  library function with a test, e.g. ``birefjax.scene``).
- Every config in ``configs/`` resolves against its experiment's schema,
  full and ``--smoke`` (no computation).
"""

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = sorted((ROOT / "experiments").glob("*.py"))
CONFIGS = sorted((ROOT / "configs").glob("*.toml"))
# scipy: the peer baseline bench_fit times the library against.
ALLOWED = {"birefjax", "numpy", "jax", "jaxlib", "matplotlib", "colour", "tomli_w", "equinox", "optimistix", "scipy"}


def _imports(path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                yield "." * node.level + (node.module or "")
            else:
                yield node.module


@pytest.mark.parametrize("path", EXPERIMENTS, ids=lambda p: p.name)
def test_experiment_imports_only_the_library(path):
    stems = {p.stem for p in EXPERIMENTS}
    for name in _imports(path):
        top = name.split(".")[0]
        assert not name.startswith("."), f"{path.name}: relative import {name}"
        assert top not in stems, f"{path.name} imports the experiment {top}"
        assert not top.startswith("_"), f"{path.name} imports the helper module {top}"
        assert top in ALLOWED or top in sys.stdlib_module_names, f"{path.name} imports {top}"


def test_no_helper_modules_in_experiments():
    assert [p.name for p in EXPERIMENTS if p.name.startswith("_")] == []


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
@pytest.mark.parametrize("smoke", [False, True])
def test_config_resolves(path, smoke):
    from birefjax.cli import resolve_config

    mod, cfg = resolve_config(path, [], smoke)
    assert isinstance(cfg, mod.Config) and callable(mod.run)
