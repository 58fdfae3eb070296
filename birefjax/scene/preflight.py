"""Checks of a built config that the CLI runs before a run and in ``check``
(:func:`birefjax.cli.preflight`), so that ``check`` refuses what ``run`` would:

- every diffusion profile a config names (a field ``profile`` or ``profiles``)
  is a registered one (:func:`birefjax.scatter.profile_names`);
- with the tabulated profile ``"mc_table"`` named anywhere, every medium of
  the config (a :class:`~birefjax.scene.MediumConfig` section) lies on the
  shipped table grid: g and both relative indices η = n_o/n_outside,
  n_e/n_outside inside the grid and the tables around them present. Under
  ``jit`` the table evaluators clamp g and η to the grid; the fit path already
  refuses such values (issue 14), the renderer now does too (issue 29);
- with the slab profile ``"mc_table"`` named (``render.slab_profile``, the
  finite-thickness tables of :func:`birefjax.scatter.tables.slab_table_pair`),
  the same for the shipped slab tables (``birefjax/data/slab_tables``).

The grid is read from the table *file names* (``g<g>_eta<η>.npz``,
:func:`birefjax.scatter.tables.table_filename`), so no table is loaded
and no JAX starts for the range check.
"""

import math
import re
from importlib import resources
from pathlib import Path

from ..config import walk_fields
from ..errors import ConfigError
from .sections import MediumConfig

__all__ = ["PROFILE_FIELDS", "SLAB_PROFILE_FIELDS", "TABULATED_PROFILES", "TABULATED_SLAB_PROFILES", "config_profiles",
           "config_slab_profiles", "config_media", "shipped_table_grid", "check_profiles", "check_table_media",
           "check_slab_media"]

PROFILE_FIELDS = ("profile", "profiles")
SLAB_PROFILE_FIELDS = ("slab_profile",)
TABULATED_PROFILES = ("mc_table",)
TABULATED_SLAB_PROFILES = ("mc_table",)
_TABLE_NAME = re.compile(r"^g(-?\d+(?:\.\d+)?)_eta(\d+(?:\.\d+)?)\.npz$")


def config_profiles(cfg, fields=PROFILE_FIELDS) -> list[tuple[str, str]]:
    """``[(dotted key, profile name)]`` of every ``profile``/``profiles`` field (or of ``fields``)."""
    out = []
    for key, f, v in walk_fields(cfg):
        if f.name in fields:
            if isinstance(v, str):
                out.append((key, v))
            elif isinstance(v, tuple):
                out.extend((f"{key}[{i}]", x) for i, x in enumerate(v) if isinstance(x, str))
    return out


def config_slab_profiles(cfg) -> list[tuple[str, str]]:
    """``[(dotted key, slab profile name)]`` of every ``slab_profile`` field."""
    return config_profiles(cfg, SLAB_PROFILE_FIELDS)


def config_media(cfg) -> list[tuple[str, MediumConfig]]:
    """``[(dotted key, section)]`` of every :class:`MediumConfig` in a config."""
    return [(key, v) for key, _, v in walk_fields(cfg) if isinstance(v, MediumConfig)]


def shipped_table_grid(folder=None, kind="profile_tables") -> tuple[list[float], list[float], set]:
    """(sorted g values, sorted η values, {(g, η) present}) of the tables in
    ``folder`` (default the shipped ones of ``kind``: ``"profile_tables"``
    or ``"slab_tables"``), from their file names."""
    folder = Path(folder) if folder is not None else Path(str(resources.files("birefjax") / "data" / kind))
    present = set()
    for p in folder.glob("g*_eta*.npz") if folder.is_dir() else ():
        m = _TABLE_NAME.match(p.name)
        if m:
            present.add((float(m.group(1)), float(m.group(2))))
    return sorted({g for g, _ in present}), sorted({e for _, e in present}), present


def _neighbours(values, x, tol=1e-6):
    """Grid values whose tables an interpolation at x uses (weight > tol)."""
    if len(values) == 1:
        return [values[0]]
    i = max(0, min(len(values) - 2, sum(1 for v in values if v <= x) - 1))
    t = (x - values[i]) / (values[i + 1] - values[i])
    return [v for v, w in ((values[i], 1 - t), (values[i + 1], t)) if w > tol]


def check_profiles(cfg, config_path=None):
    """Every profile and slab profile name of the config is registered (one-line ConfigError naming the key)."""
    named, slabs = config_profiles(cfg), config_slab_profiles(cfg)
    if named:
        from ..scatter import profile_names

        known = profile_names()
        for key, name in named:
            if name not in known:
                raise ConfigError(f"unknown diffusion profile {name!r}; choose one of {', '.join(known)}",
                                  path=config_path, key=key)
    if slabs:
        from ..scatter import slab_profile_names

        known = slab_profile_names()
        for key, name in slabs:
            if name not in known:
                raise ConfigError(f"unknown slab profile {name!r}; choose one of {', '.join(known)}",
                                  path=config_path, key=key)


def check_table_media(cfg, config_path=None, folder=None):
    """With a tabulated profile named, every medium's g and η lie on the table
    grid (no clamping: one-line ConfigError naming the medium's key)."""
    tab = [(k, n) for k, n in config_profiles(cfg) if n in TABULATED_PROFILES]
    if tab:
        _check_media_on_grid(cfg, config_path, shipped_table_grid(folder), "profile table", f"profile {tab[0][1]!r}, {tab[0][0]}",
                             folder)


def check_slab_media(cfg, config_path=None, folder=None):
    """With a tabulated slab profile named (``render.slab_profile = "mc_table"``),
    every medium's g and η lie on the slab table grid (no clamping: one-line
    ConfigError naming the medium's key)."""
    tab = [(k, n) for k, n in config_slab_profiles(cfg) if n in TABULATED_SLAB_PROFILES]
    if tab:
        _check_media_on_grid(cfg, config_path, shipped_table_grid(folder, "slab_tables"), "slab table",
                             f"slab profile {tab[0][1]!r}, {tab[0][0]}", folder)


def _check_media_on_grid(cfg, config_path, grid, what, named, folder):
    gs, es, present = grid
    if not present:
        raise ConfigError(f"no {what}s (g*_eta*.npz) found", path=folder)
    tol = 1e-6
    for key, m in config_media(cfg):
        etas = {"n_o": m.n_o / m.n_outside, "delta_n": (m.n_o + m.delta_n) / m.n_outside}
        why = f"(the tables of {named}, have no extrapolation)"
        if not (gs[0] - tol <= m.g <= gs[-1] + tol):
            raise ConfigError(f"g = {m.g:g} is outside the {what} grid [{gs[0]:g}, {gs[-1]:g}] {why}",
                              path=config_path, key=f"{key}.g")
        for name, eta in etas.items():
            if not (math.isfinite(eta) and es[0] - tol <= eta <= es[-1] + tol):
                raise ConfigError(f"eta = {name}/n_outside = {eta:.6g} is outside the {what} grid "
                                  f"[{es[0]:g}, {es[-1]:g}] {why}", path=config_path, key=f"{key}.{name}")
            for gv in _neighbours(gs, m.g):
                for ev in _neighbours(es, eta):
                    if (gv, ev) not in present:
                        raise ConfigError(f"the {what} for g = {gv:g}, eta = {ev:g} is not built (needed "
                                          f"for g = {m.g:g}, eta = {eta:.6g})", path=config_path, key=f"{key}.{name}")
