"""Build the finite-thickness Monte Carlo tables behind ``scatter.tables.slab_table_pair``.

Per grid point (g, η) and optical thickness node d̃ (mean free paths), one
:func:`birefjax.montecarlo.build_slab_node` run (σa = 0, σt = 1, slab
0 < z < d̃, normal pencil beam) tallies lit-face and far-face exits by (ρ̃, k),
plus a few-interaction supplement (a second run stopped at ``few_k_max``
interactions, merged into both faces' k < ``few_k_max`` columns, as the
half-space tables). Resumable per node: each node is its own file under
``<folder>/nodes/`` (``g<g>_eta<η>_d<d̃>.npz``; its supplement under
``nodes/few_interaction/``), kept when it was built with the same photons,
seed, K_max and bins; a (g, η) whose nodes are all there is merged into
``<folder>/g<g>_eta<η>.npz`` (format ``birefjax-slab-table/1``). The shipped
files are copied from the folder into ``birefjax/data/slab_tables/``. Why an
experiment of its own and not a mode of ``profile_tables``: another file
format and grid axis, and nodes as the unit of resumption; the half-space
tables' config and builds stay as they are. Format, nodes and errors:
``papers/slab-tables.md``.
"""

import dataclasses
import json
import os
import time

from birefjax.config import ExperimentConfig, param, section


@dataclasses.dataclass(frozen=True)
class TablesSection:
    """The (g, η, d̃) grid and the photons per node."""

    g_values: tuple[float, ...] = param((0.0, 0.5, 0.9), doc="HG mean cosines of the grid", nonempty=True)
    eta_values: tuple[float, ...] = param((1.0, 1.025, 1.05, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8), doc="relative indices n_medium/n_outside of the grid", nonempty=True)
    thickness: tuple[float, ...] = param((0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0), doc="optical thickness nodes d̃ = σt·d (mean free paths), increasing", nonempty=True, gt=0)
    thickness_high_g: tuple[float, ...] = param((0.25, 0.595, 1.414, 3.364, 8.0, 19.03, 45.25, 107.6, 256.0), doc="the nodes for g >= high_g (as many as thickness): the same transport range needs more mean free paths there", nonempty=True, gt=0)
    high_g: float = param(0.7, doc="g from which thickness_high_g is used", ge=0, le=1)
    n_photons: int = param(200_000, doc="photons per node", ge=1)
    batch: int = param(1024, doc="photon lanes per stream", ge=1)
    streams: int = param(0, doc="lane sets of the walk (0: one per device)", ge=0)
    folder: str = param("../runs/slab_tables", doc="output folder, relative to the config file (empty: the run folder)")
    few_photons: int = param(1_000_000, doc="photons of each node's few-interaction supplement (0: none)", ge=0)
    few_k_max: int = param(64, doc="interactions at which the supplement's photons stop (2 ... 64)", ge=2, le=64)

    def validate(self):
        if any(not (0.0 <= g < 1.0) for g in self.g_values):
            return "g_values", "every g must be in [0, 1)"
        if any(not (e >= 1.0) for e in self.eta_values):
            return "eta_values", "every eta must be >= 1"
        for name in ("thickness", "thickness_high_g"):
            if list(getattr(self, name)) != sorted(set(getattr(self, name))):
                return name, "the nodes must increase"
        if len(self.thickness_high_g) != len(self.thickness):
            return "thickness_high_g", "needs as many nodes as thickness"
        return None


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    tables: TablesSection = section(TablesSection)


SMOKE = {"tables.g_values": [0.0], "tables.eta_values": [1.4], "tables.thickness": [0.5, 4.0],
         "tables.thickness_high_g": [0.5, 16.0],
         "tables.n_photons": 2048, "tables.few_photons": 2048, "tables.few_k_max": 16,
         "tables.batch": 256, "tables.folder": ""}
HOST_DEVICES = True


def node_filename(g, eta, d):
    return f"g{float(g):.2f}_eta{float(eta):.2f}_d{float(d):.3f}.npz"


def node_key(seed, g, eta, d):
    """The PRNG key of one node (independent of the grid's extent and of the
    half-space tables' keys)."""
    import jax

    base = jax.random.fold_in(jax.random.key(seed), round(g * 1000) * 10_000 + round(eta * 1000))
    return jax.random.fold_in(jax.random.fold_in(base, 2_000_000), round(float(d) * 1000))


def few_key(seed, g, eta, d, k_max):
    import jax

    return jax.random.fold_in(node_key(seed, g, eta, d), 1_000_000 + k_max)


def _same_settings(path, n_photons, seed, k_max):
    from birefjax.errors import InputError
    from birefjax.montecarlo import default_k_edges, default_rho_edges
    from birefjax.scatter.tables import SlabTable

    if not path.exists():
        return None
    try:
        t = SlabTable.load(path)
    except InputError as e:  # never rebuilt over without a word
        raise InputError(f"a file in the way of a slab node is not a readable slab table ({e}); delete it to "
                         "have it rebuilt", key="tables.folder") from None
    R = t.reflect[0]
    ok = (R.n_photons == n_photons and json.loads(R.provenance).get("seed") == seed and R.k_max == k_max
          and R.k_edges.shape == default_k_edges().shape and (R.k_edges == default_k_edges()).all()
          and R.rho_edges.shape == default_rho_edges().shape and (R.rho_edges == default_rho_edges()).all())
    return t if ok else None


def check_inputs(cfg, config_path):
    """Preflight: ``tables.folder`` is a folder (or absent) and every node file
    already there opens (a corrupt one is refused, never overwritten)."""
    from pathlib import Path

    from birefjax.errors import InputError

    t = cfg.tables
    if t.folder:
        folder = Path(config_path).resolve().parent / t.folder
        if folder.exists() and not folder.is_dir():
            raise InputError(f"{folder} is not a folder", path=config_path, key="tables.folder")
        for p in sorted((folder / "nodes").glob("*.npz")) + sorted((folder / "nodes" / "few_interaction").glob("*.npz")):
            _same_settings(p, -1, cfg.seed, 0)


def _node(cfg, ctx, nodes, g, eta, d):
    """Build (or keep) one node and its supplement; (table, built?)."""
    from birefjax.montecarlo import build_slab_node, default_k_max, save_slab_table
    from birefjax.scatter.tables import SlabTable

    t = cfg.tables
    path = nodes / node_filename(g, eta, d)
    k_max = default_k_max(g)
    tab = _same_settings(path, t.n_photons, cfg.seed, k_max)
    built = tab is None
    if built:
        tab = build_slab_node(node_key(cfg.seed, g, eta, d), g=g, eta=eta, thickness=d, n_photons=t.n_photons,
                              k_max=k_max, batch=t.batch, streams=t.streams or None, progress=False, seed=cfg.seed)
        save_slab_table(tab, path)
    R = tab.reflect[0]
    few_done = t.few_photons == 0 or (R.few_n_photons == t.few_photons and R.few_k_max == t.few_k_max
                                      and json.loads(R.few_provenance).get("seed") == cfg.seed)
    if not few_done:
        few_path = nodes / "few_interaction" / path.name
        few = _same_settings(few_path, t.few_photons, cfg.seed, t.few_k_max)
        if few is None:
            few_path.parent.mkdir(parents=True, exist_ok=True)
            few = build_slab_node(few_key(cfg.seed, g, eta, d, t.few_k_max), g=g, eta=eta, thickness=d,
                                  n_photons=t.few_photons, k_max=t.few_k_max, batch=t.batch,
                                  streams=t.streams or None, progress=False, seed=cfg.seed)
            save_slab_table(few, few_path)
        tab = SlabTable(g=tab.g, eta=tab.eta, thickness=tab.thickness,
                        reflect=(R.with_few_interaction(few.reflect[0]),),
                        transmit=(tab.transmit[0].with_few_interaction(few.transmit[0]),))
        save_slab_table(tab, path)
        built = True
    return tab, built


def run(cfg, ctx):
    from birefjax.montecarlo import save_slab_table
    from birefjax.scatter.tables import SlabTable, table_filename

    t = cfg.tables
    folder = ctx.resolve(t.folder) if t.folder else ctx.out_dir
    nodes = folder / "nodes"
    nodes.mkdir(parents=True, exist_ok=True)
    shown = folder if t.folder else ctx.final_dir
    grid = [(g, e) for g in sorted(t.g_values) for e in sorted(t.eta_values)]
    rows = []
    for g, eta in ctx.progress(grid, desc="slab tables", total=len(grid)):
        t0 = time.perf_counter()
        per, n_built = [], 0
        for d in (t.thickness_high_g if g >= t.high_g else t.thickness):
            tab, built = _node(cfg, ctx, nodes, g, eta, d)
            per.append(tab)
            n_built += built
        merged = SlabTable.merge(per)
        path = folder / table_filename(g, eta)
        save_slab_table(merged, path)
        dt = time.perf_counter() - t0
        ctx.timings.add("tables.build_s", dt)
        prov = merged.provenance_list
        rows.append({
            "g": g, "eta": eta, "file": str(shown / path.name), "bytes": os.path.getsize(path),
            "nodes_built": n_built, "thickness": [float(x) for x in merged.thickness],
            "R_baseline": [float(p.get("total_reflectance", 0.0)) for p in prov],
            "T_baseline": [float(p.get("total_transmittance", 0.0)) for p in prov],
            "build_s": [p.get("build_s") for p in prov], "truncated_fraction": [r.truncated_fraction for r in merged.reflect],
            "loadavg": os.getloadavg()[0],
        })
        ctx.log(f"slab table g={g:.2f} eta={eta:.2f}: {n_built} nodes built in {dt:.0f} s, "
                f"{rows[-1]['bytes'] / 1024:.0f} KiB")
    out = {"folder": str(shown), "tables": rows, "total_bytes": sum(r["bytes"] for r in rows)}
    ctx.write_json("slab_tables.json", out)
    print(f"slab tables: {len(rows)} in {shown}, {out['total_bytes'] / 1e6:.2f} MB")
    return out
