"""Build the Monte Carlo profile tables behind ``scatter.tabulated_profile``.

One :func:`birefjax.montecarlo.build_profile_table` run (σa = 0, σt = 1,
half-space, normal pencil beam) per grid point (g, η), written as
``g<g>_eta<η>.npz`` into ``tables.folder`` (relative to the config file;
empty = the run folder). Resumable: a table already in the folder that was
built with the same settings (photons, seed, K_max, bins) is kept, not
rebuilt. Tables are built g-major in increasing cost (cost per photon grows
like 1/(1 − g)). With ``tables.few_photons`` > 0 each table gains a
few-interaction supplement (a second baseline run stopped at
``few_k_max`` interactions, its own file under ``few_interaction/``,
merged into the table's k < ``few_k_max`` columns;
:meth:`birefjax.scatter.tables.ProfileTable.with_few_interaction`); a
table whose supplement has the same photons, K_f and seed is kept. The shipped tables are copied from the folder into
``birefjax/data/profile_tables/``; formats and errors:
``papers/profile-tables.md``. ``[check]``: independent slab walks against the
tables and the diffusion profiles with the issue's pass criteria
(``profile_tables_check.json``, ``profile_tables_check.png``);
``tables.build = false`` with ``check.folder = "shipped"`` checks the shipped
tables without building any.
"""

import dataclasses
import json
import os
import time

from birefjax.config import ExperimentConfig, param, section


@dataclasses.dataclass(frozen=True)
class TablesSection:
    """The (g, η) grid and the photons per table."""

    g_values: tuple[float, ...] = param((0.0, 0.15, 0.3, 0.5, 0.7, 0.8, 0.9, 0.95), doc="HG mean cosines of the grid", nonempty=True)
    eta_values: tuple[float, ...] = param((1.0, 1.025, 1.05, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8), doc="relative indices n_medium/n_outside of the grid", nonempty=True)
    n_photons: int = param(200_000, doc="photons per table", ge=1)
    batch: int = param(1024, doc="photon lanes per stream", ge=1)
    streams: int = param(0, doc="lane sets of the walk (0: one per device; else a multiple of the device count, see [run] devices)", ge=0)
    folder: str = param("../runs/profile_tables", doc="output folder of the tables, relative to the config file (empty: the run folder)")
    build: bool = param(True, doc="build (or keep) the grid's tables; false: build nothing, only run [check]")
    few_photons: int = param(4_000_000, doc="photons of each table's few-interaction supplement (0: none): a second baseline run stopped at few_k_max interactions, merged into the k < few_k_max columns", ge=0)
    few_k_max: int = param(64, doc="interactions at which the supplement's photons stop (2 ... 64: every k below is an exact column)", ge=2, le=64)

    def validate(self):
        if any(not (0.0 <= g < 1.0) for g in self.g_values):
            return "g_values", "every g must be in [0, 1)"
        if any(not (e >= 1.0) for e in self.eta_values):
            return "eta_values", "every eta must be >= 1"
        return None


@dataclasses.dataclass(frozen=True)
class CheckSection:
    """Validation against independent slab Monte Carlo runs (after the build):
    every albedo′ × (g, η) case whose tables are in the folder."""

    n_photons: int = param(0, doc="photons per independent MC case (0: no check)", ge=0)
    albedo_prime: tuple[float, ...] = param((0.3, 0.9, 0.99), doc="reduced albedos σs′/σt′ of the cases (0 < α′ < 1)", nonempty=True, gt=0, lt=1)
    g_eta: tuple[tuple[float, float], ...] = param(((0.0, 1.0), (0.5, 1.4), (0.85, 1.33), (0.9, 1.55)), doc="(g, η) of the cases (between grid points too)", nonempty=True)
    n_annuli: int = param(8, doc="log-spaced annuli of r σt′ in [0.05, 20]", ge=1)
    batch: int = param(1024, doc="photon lanes per stream of the check runs", ge=1)
    folder: str = param("", doc="tables the check reads: empty = tables.folder, \"shipped\" = the package's tables")
    rel_tol: float = param(0.02, doc="an annulus passes when |model − MC| <= max(rel_tol·MC, z_tol·σ_MC)", gt=0)
    z_tol: float = param(2.0, doc="see rel_tol", gt=0)
    total_rel_tol: float = param(0.005, doc="R_d passes when |model/MC − 1| <= total_rel_tol", gt=0)


@dataclasses.dataclass(frozen=True)
class ObliqueSection:
    """Oblique-beam tables (``scatter.tables.oblique``): per (g, η) one
    baseline run per internal polar angle θ_t, tallied by (ρ̃, φ, k); resumable
    per θ node (``nodes/`` under the folder), merged per (g, η)."""

    build: bool = param(False, doc="build (or keep) the oblique tables")
    g_values: tuple[float, ...] = param((0.0,), doc="HG mean cosines", nonempty=True)
    eta_values: tuple[float, ...] = param((1.5, 1.61, 1.7), doc="relative indices n_medium/n_outside", nonempty=True)
    theta_t_deg: tuple[float, ...] = param((0.0, 10.0, 20.0, 30.0, 40.0, 50.0), doc="internal polar angles of the beam", unit="deg", nonempty=True)
    n_photons: int = param(1_000_000, doc="photons per θ node", ge=1)
    n_azimuth: int = param(16, doc="azimuth bins over [0, π]", ge=1)
    batch: int = param(1024, doc="photon lanes per stream", ge=1)
    folder: str = param("../runs/oblique_tables", doc="output folder, relative to the config file (empty: the run folder)")
    check_photons: int = param(0, doc="photons of each slab walk that the beam-spot slices (profile mc_table, the shipped oblique tables) are checked against (0: no check)", ge=0)
    check_incidence_deg: tuple[float, ...] = param((0.0, 30.0, 45.0, 60.0), doc="beam incidences of the check", unit="deg", nonempty=True)
    check_delta_n: tuple[float, ...] = param((0.0,), doc="Δn of the check's seed-material media (0: isotropic walk; else the birefringent walk, axis along the normal tilted by check_axis_theta_deg in the plane of incidence)", nonempty=True)
    check_n_o: float = param(1.61, doc="ordinary index of the check media (the seed's 1.61; calcite 1.6583 at 589.3 nm)", ge=1.0)
    check_axis_theta_deg: float = param(60.0, doc="optic-axis tilt of the birefringent check media", unit="deg")
    check_half_width: float = param(4.0, doc="half width of the check maps", unit="mm", gt=0)
    check_pixels: int = param(24, doc="pixels per side of the check maps", ge=4)

    def validate(self):
        if any(not (0.0 <= t < 90.0) for t in self.theta_t_deg):
            return "theta_t_deg", "every theta_t must be in [0, 90)"
        if any(not (e >= 1.0) for e in self.eta_values):
            return "eta_values", "every eta must be >= 1"
        return None


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    tables: TablesSection = section(TablesSection)
    check: CheckSection = section(CheckSection)
    oblique: ObliqueSection = section(ObliqueSection)


SMOKE = {"tables.g_values": [0.0, 0.5], "tables.eta_values": [1.0, 1.4], "tables.n_photons": 2048,
         "tables.few_photons": 2048, "tables.few_k_max": 16,
         "tables.batch": 256, "tables.folder": "", "check.n_photons": 1024, "check.albedo_prime": [0.9],
         "check.g_eta": [[0.25, 1.2]], "check.n_annuli": 3, "check.batch": 256, "oblique.build": False}
HOST_DEVICES = True


def table_key(seed, g, eta):
    """The PRNG key of one grid point (independent of the grid's extent)."""
    import jax

    return jax.random.fold_in(jax.random.key(seed), round(g * 1000) * 10_000 + round(eta * 1000))


def oblique_key(seed, g, eta, theta_t_deg):
    """The PRNG key of one oblique θ node."""
    import jax

    return jax.random.fold_in(table_key(seed, g, eta), 2_000_000 + round(theta_t_deg * 100))


def oblique_tables(cfg, ctx, folder):
    """Build (or keep) every oblique θ node, merge them per (g, η) into
    ``folder``; rows of the results."""
    from birefjax.errors import InputError
    from birefjax.montecarlo import build_oblique_table, save_oblique_table
    from birefjax.scatter.tables import ObliqueTable, table_filename

    o = cfg.oblique
    rows = []
    for g in sorted(o.g_values):
        for eta in sorted(o.eta_values):
            nodes = []
            for th in sorted(o.theta_t_deg):
                path = folder / "nodes" / table_filename(g, eta).replace(".npz", f"_th{th:05.2f}.npz")
                t0 = time.perf_counter()
                node = None
                if path.exists():
                    try:
                        node = ObliqueTable.load(path, g=g, eta=eta)
                    except InputError as e:
                        raise InputError(f"a file in the way of an oblique node is unreadable ({e}); delete it",
                                         key="oblique.folder") from None
                    prov = node.nodes[0].provenance_dict
                    if node.nodes[0].n_photons != o.n_photons or prov.get("seed") != cfg.seed \
                            or node.n_azimuth != o.n_azimuth or float(node.theta_t_deg[0]) != th:
                        node = None
                kept = node is not None
                if not kept:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    node = build_oblique_table(oblique_key(cfg.seed, g, eta, th), g=g, eta=eta, theta_t_deg=th,
                                               n_photons=o.n_photons, n_azimuth=o.n_azimuth, batch=o.batch,
                                               progress=False, seed=cfg.seed)
                    save_oblique_table(node, path)
                dt = time.perf_counter() - t0
                ctx.timings.add("oblique.build_s", dt)
                ctx.log(f"oblique g={g:.2f} eta={eta:.3f} theta_t={th:g}: {'kept' if kept else f'built in {dt:.0f} s'}")
                nodes.append(node)
            merged = ObliqueTable.merge(nodes)
            out = folder / table_filename(g, eta)
            save_oblique_table(merged, out)
            rows.append({"g": g, "eta": eta, "theta_t_deg": list(merged.theta_t_deg), "file": str(out),
                         "bytes": os.path.getsize(out), "n_photons": o.n_photons, "loadavg": os.getloadavg()[0]})
    return rows


def oblique_check(cfg, ctx):
    """The beam-spot slices' multiple-scattering map (``mc_table``: the
    shipped oblique tables; and the radial source of the normal-incidence
    tables, as before them) against the slab walk's map (all exits minus the
    once-scattered ones) of the seed material at each incidence and Δn:
    rel. L2 over the map, beside the walk's own noise (its pixels' standard
    errors, √(σ² − σ₁²) for the multiple part)."""
    import math

    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax import scatter
    from birefjax.materials import seed_table2_medium
    from birefjax.montecarlo import simulate_slab
    from birefjax.optics.frame import beam_direction
    from birefjax.render import RenderSettings, beam_spot_maps

    o = cfg.oblique
    h, npx = o.check_half_width, o.check_pixels
    edges = np.linspace(-h, h, npx + 1)
    xs = jnp.asarray(0.5 * (edges[1:] + edges[:-1]))
    rows = []
    for i, (dn, inc) in enumerate((d, a) for d in o.check_delta_n for a in o.check_incidence_deg):
        tilt = math.radians(o.check_axis_theta_deg)
        med = seed_table2_medium(optic_axis=(math.sin(tilt), 0.0, math.cos(tilt)))
        med = type(med)(med.sigma_a, med.sigma_s, med.g, n_o=o.check_n_o, delta_n=dn, optic_axis=med.optic_axis,
                        n_outside=med.n_outside)
        t0 = time.perf_counter()
        res = simulate_slab(jax.random.fold_in(jax.random.key(cfg.seed + 7), i), med, n_photons=o.check_photons,
                            r_edges=[0.0, h], incidence_deg=inc, map_half_width=h, map_pixels=npx, progress=False)
        mc_s = time.perf_counter() - t0
        walk = np.asarray(res.surface_map - res.single_surface_map, np.float64)
        err = np.sqrt(np.maximum(res.surface_map_errors ** 2 - res.single_surface_map_errors ** 2, 0))
        norm = float(np.sqrt(np.sum(walk ** 2)))
        noise = float(np.sqrt(np.sum(err ** 2)) / norm)
        row = {"n_o": o.check_n_o, "delta_n": dn, "axis_theta_deg": o.check_axis_theta_deg, "incidence_deg": inc, "n_photons": o.check_photons, "mc_s": mc_s, "walk_noise": noise}
        st = RenderSettings(single_o=False, single_e=False, multiple=True, profile="mc_table").for_medium(dn)
        st = st.replace(single_e=dn != 0)
        d = beam_direction(math.radians(inc))
        for name, fn in (("oblique", None), ("radial", "mc_table")):
            m = np.asarray(beam_spot_maps(d, med, xs, xs, st, supersample=2,
                                          profile_fn=None if fn is None else scatter.profile(fn))["multiple"],
                           np.float64)
            m = m.reshape(walk.shape)
            rel = float(np.sqrt(np.sum((m - walk) ** 2)) / norm)
            row[name] = {"rel_l2": rel, "beyond_noise": math.sqrt(max(rel * rel - noise * noise, 0.0)),
                         "total_ratio": float(m.sum() / walk.sum())}
        rows.append(row)
        ctx.log(f"oblique check n_o={o.check_n_o:g} dn={dn:+.4f} {inc:g} deg ({o.check_photons} photons, noise {noise:.4f}): "
                f"oblique tables {row['oblique']['rel_l2']:.4f} (beyond noise {row['oblique']['beyond_noise']:.4f}), "
                f"radial source {row['radial']['rel_l2']:.4f}")
    ctx.write_json("oblique_check.json", {"rows": rows})
    return rows


def few_key(seed, g, eta, k_max):
    """The PRNG key of one grid point's few-interaction supplement."""
    import jax

    return jax.random.fold_in(table_key(seed, g, eta), 1_000_000 + k_max)


def _same_settings(path, n_photons, seed, k_max):
    from birefjax.errors import InputError
    from birefjax.montecarlo import ProfileTable, default_k_edges, default_rho_edges

    if not path.exists():
        return None
    try:
        t = ProfileTable.load(path)
    except InputError as e:  # never rebuilt over without a word
        raise InputError(f"a file in the way of a table is not a readable profile table ({e}); delete it to "
                         "have it rebuilt", key="tables.folder") from None
    prov = t.provenance_dict
    ok = (t.n_photons == n_photons and prov.get("seed") == seed and t.k_max == k_max
          and t.k_edges.shape == default_k_edges().shape and (t.k_edges == default_k_edges()).all()
          and t.rho_edges.shape == default_rho_edges().shape and (t.rho_edges == default_rho_edges()).all())
    return t if ok else None


def check_inputs(cfg, config_path):
    """Preflight: ``tables.folder`` is a folder (or absent), every table file
    already there opens (a corrupt one is refused, never overwritten without a
    word), and a ``check.folder`` other than "" / "shipped" holds tables."""
    from pathlib import Path

    from birefjax.errors import InputError
    from birefjax.scatter.tables import table_filename

    base = Path(config_path).resolve().parent
    t = cfg.tables
    if t.folder:
        folder = base / t.folder
        if folder.exists() and not folder.is_dir():
            raise InputError(f"{folder} is not a folder", path=config_path, key="tables.folder")
        if t.build:
            for g in t.g_values:
                for eta in t.eta_values:
                    for p in (folder / table_filename(g, eta), folder / "few_interaction" / table_filename(g, eta)):
                        _same_settings(p, t.n_photons, cfg.seed, 0)
    c = cfg.check
    if c.n_photons > 0 and c.folder not in ("", "shipped"):
        folder = base / c.folder
        if not folder.is_dir() or not any(folder.glob("g*_eta*.npz")):
            raise InputError(f"{folder} holds no profile tables (g*_eta*.npz)", path=config_path, key="check.folder")


def _table(cfg, ctx, path, shown, g, eta):
    """Build (or keep, when ``path`` holds the same settings) the table of
    (g, η) and its few-interaction supplement; its row of the results."""
    from birefjax.montecarlo import (
        build_profile_table,
        default_k_max,
        save_profile_table,
    )

    t = cfg.tables
    k_max = default_k_max(g)
    t0 = time.perf_counter()
    tab = _same_settings(path, t.n_photons, cfg.seed, k_max)
    skipped = tab is not None
    if not skipped:
        tab = build_profile_table(table_key(cfg.seed, g, eta), g=g, eta=eta, n_photons=t.n_photons,
                                  k_max=k_max, batch=t.batch, streams=t.streams or None, progress=False, seed=cfg.seed)
        save_profile_table(tab, path)
    few_done = t.few_photons == 0 or (tab.few_n_photons == t.few_photons and tab.few_k_max == t.few_k_max
                                      and json.loads(tab.few_provenance).get("seed") == cfg.seed)
    if not few_done:
        # the supplement's own file (resumable on its own), then merged into the table
        few_path = path.parent / "few_interaction" / path.name
        few = _same_settings(few_path, t.few_photons, cfg.seed, t.few_k_max)
        if few is None:
            few_path.parent.mkdir(parents=True, exist_ok=True)
            few = build_profile_table(few_key(cfg.seed, g, eta, t.few_k_max), g=g, eta=eta, n_photons=t.few_photons,
                                      k_max=t.few_k_max, batch=t.batch, streams=t.streams or None, progress=False,
                                      seed=cfg.seed)
            save_profile_table(few, few_path)
        tab = tab.with_few_interaction(few)
        save_profile_table(tab, path)
        skipped = False
    dt = time.perf_counter() - t0
    ctx.timings.add("tables.build_s", dt)
    prov = tab.provenance_dict
    row = {
        "g": g, "eta": eta, "file": str(shown / path.name), "bytes": os.path.getsize(path), "skipped": skipped,
        "n_photons": tab.n_photons, "k_max": tab.k_max, "truncated_fraction": tab.truncated_fraction,
        "few_n_photons": tab.few_n_photons, "few_k_max": tab.few_k_max,
        "total_reflectance_baseline": prov.get("total_reflectance"), "build_s": prov.get("build_s"),
        "streams": prov.get("streams"), "devices": prov.get("devices"),
        "loadavg": os.getloadavg()[0],
    }
    ctx.log(f"table g={g:.2f} eta={eta:.2f}: {'kept' if skipped else f'built in {dt:.0f} s'}, "
            f"truncated {tab.truncated_fraction:.4f}, {row['bytes'] / 1024:.0f} KiB")
    return row


def run(cfg, ctx):
    from birefjax.scatter.tables import table_filename

    t = cfg.tables
    folder = ctx.resolve(t.folder) if t.folder else ctx.out_dir
    if t.build:
        folder.mkdir(parents=True, exist_ok=True)
    shown = folder if t.folder else ctx.final_dir  # where the files end up
    grid = [(g, e) for g in sorted(t.g_values) for e in sorted(t.eta_values)] if t.build else []
    rows = []
    bar = ctx.progress(grid, desc="tables", total=len(grid))
    for g, eta in bar:
        rows.append(_table(cfg, ctx, folder / table_filename(g, eta), shown, g, eta))
    out = {"folder": str(shown), "tables": rows, "total_bytes": sum(r["bytes"] for r in rows),
           "n_built": sum(not r["skipped"] for r in rows)}
    if cfg.oblique.build:
        ob = ctx.resolve(cfg.oblique.folder) if cfg.oblique.folder else ctx.out_dir
        ob.mkdir(parents=True, exist_ok=True)
        out["oblique"] = oblique_tables(cfg, ctx, ob)
    if cfg.oblique.check_photons > 0:
        out["oblique_check"] = oblique_check(cfg, ctx)
    if cfg.check.n_photons > 0:
        out["check"] = _check(cfg, ctx, folder if cfg.check.folder == "" else
                              (None if cfg.check.folder == "shipped" else ctx.resolve(cfg.check.folder)))
    ctx.write_json("profile_tables.json", out)
    print(f"profile tables: {len(rows)} in {shown} ({out['n_built']} built), {out['total_bytes'] / 1e6:.2f} MB")
    return out


def _check(cfg, ctx, folder):
    """Independent slab MC (absorbing, its own seed) against the tables and
    the diffusion profiles: annulus averages over 0.05 ≤ r σt′ ≤ 20 and R_d,
    both per entering photon; σt′ = 1 mm⁻¹. Every model is compared with the
    MC's total R(r) (what a measurement sees): the diffusion profiles are
    their registered (multiple-scattering) entries. ``folder`` None: the
    shipped tables.

    Pass criteria (the issue's): an annulus passes when |model − MC| ≤
    max(rel_tol·MC, z_tol·σ_MC); R_d passes when |model/MC − 1| ≤
    total_rel_tol. How much quieter the reference is than the tables:
    ``photon_ratio`` (reference photons / table photons) and, per annulus,
    ``noise_ratio`` = (table relative noise at the annulus' geometric centre,
    ``scatter.tabulated_profile_noise`` / reference relative error)², an
    upper bound on the reference's advantage in photons per bin (the
    annulus mean of the table is quieter than its value at one point)."""
    import math

    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax import scatter
    from birefjax.errors import InputError
    from birefjax.medium import Medium
    from birefjax.montecarlo import simulate_slab
    from birefjax.scatter.tables import (
        check_table_range,
        load_grid,
        tabulated_profile,
        tabulated_total,
    )
    from birefjax.scene import annulus_means, profile_agreement

    c = cfg.check
    fold = None if folder is None else str(folder)
    edges = np.geomspace(0.05, 20.0, c.n_annuli + 1)
    centres = np.sqrt(edges[1:] * edges[:-1])
    models = ("dipole", "better_dipole", "pbd")
    rows = []
    cases = [(a, g, e) for g, e in c.g_eta for a in c.albedo_prime]
    table_photons = int(load_grid(fold).tables[0].n_photons)
    table_few_photons = int(load_grid(fold).tables[0].few_n_photons)
    for i, (alb, g, eta) in enumerate(ctx.progress(cases, desc="check", total=len(cases))):
        try:
            check_table_range(g, eta, folder=fold)
        except InputError as err:
            rows.append({"albedo_prime": alb, "g": g, "eta": eta, "skipped": str(err)})
            continue
        sa, sp = 1.0 - alb, alb
        t0 = time.perf_counter()
        res = simulate_slab(jax.random.fold_in(jax.random.key(cfg.seed + 1), i), Medium(sa, sp / (1 - g), g, n_o=eta), n_photons=c.n_photons,
                            thickness=math.inf,
                            r_edges=edges, map_pixels=1, batch=c.batch, progress=False)
        mc_s = time.perf_counter() - t0
        ctx.timings.add("check.mc_s", mc_s)
        w = 1 - float(res.specular)
        ref, err = res.profile_values / w, res.profile_errors / w
        Rd, Rd_e = float(res.total_reflectance) / w, float(res.total_reflectance_stderr) / w
        tab = jax.jit(lambda r, sa=sa, sp=sp, g=g, eta=eta: tabulated_profile(r, sa, sp, eta, g=g, folder=fold))
        tab_noise = np.asarray(scatter.tabulated_profile_noise(jnp.asarray(centres), sa, sp, eta, g=g, folder=fold), np.float64)
        ref_rel = np.where(ref > 0, err / np.maximum(ref, 1e-300), np.inf)
        row = {"albedo_prime": alb, "g": g, "eta": eta, "n_photons": c.n_photons, "mc_s": mc_s,
               "mc_total": Rd, "mc_total_stderr": Rd_e, "mc_rel_stderr_max": float(np.max(err / ref)),
               "mc_annulus_rel_stderr": ref_rel.tolist(), "table_photons": table_photons,
               "table_few_photons": table_few_photons,
               "photon_ratio": c.n_photons / table_photons, "table_annulus_rel_noise": tab_noise.tolist(),
               "noise_ratio": (tab_noise / ref_rel) ** 2, "min_noise_ratio": None}
        row["min_noise_ratio"] = float(np.min(row["noise_ratio"]))
        row["noise_ratio"] = row["noise_ratio"].tolist()
        evals = {"mc_table": lambda r, tab=tab: tab(jnp.asarray(r))}
        for name in models:
            f = scatter.profile(name)
            evals[name] = lambda r, f=f, sa=sa, sp=sp, eta=eta: f(jnp.asarray(r), sa, sp, eta)
        # annuli the reference resolves (relative standard error ≤ 0.1)
        resolved = err <= 0.1 * ref
        row["resolved_annuli"] = resolved.tolist()
        for name, f in evals.items():
            a = profile_agreement(annulus_means(f, edges, 32), ref, err, resolved=resolved, rel_tol=c.rel_tol, z_tol=c.z_tol)
            if name == "mc_table":
                tot = float(tabulated_total(alb, eta, g=g, folder=fold))
            else:
                tot = float(scatter.profile_total(name, sa, sp, eta))
            row[name] = {"annulus_rel_err": a["rel_err"], "max_abs_rel_err": a["max_abs_rel_err"], "max_abs_z": a["max_abs_z"],
                         "resolved_max_abs_rel_err": a["resolved_max_abs_rel_err"], "resolved_rms_z": a["resolved_rms_z"],
                         "annulus_pass": a["passed"], "annuli_passed": a["n_passed"],
                         "total": tot, "total_rel_err": tot / Rd - 1, "total_z": (tot - Rd) / Rd_e,
                         "total_pass": bool(abs(tot / Rd - 1) <= c.total_rel_tol)}
        rows.append(row)
        t_ = row["mc_table"]
        ctx.log(f"check a'={alb} g={g} eta={eta} ({c.n_photons} photons = {row['photon_ratio']:.2g}x the table's; "
                f"noise ratio >= {row['min_noise_ratio']:.2g}): table {t_['annuli_passed']}/{c.n_annuli} annuli within "
                f"{c.rel_tol:.0%} or {c.z_tol:g} sigma, max |dR/R| {t_['resolved_max_abs_rel_err']:.3f} resolved "
                f"(all {t_['max_abs_rel_err']:.3f}; MC rel. error up to {row['mc_rel_stderr_max']:.3f}), "
                f"Rd {t_['total_rel_err']:+.4f} ± {Rd_e / Rd:.4f} ({'pass' if t_['total_pass'] else 'FAIL'}) | "
                + " ".join(f"{m} {row[m]['annuli_passed']}/{c.n_annuli}, Rd {row[m]['total_rel_err']:+.3f};" for m in models))
    out = {"annulus_edges_r_sigma_t_prime": edges.tolist(), "criteria": {"rel_tol": c.rel_tol, "z_tol": c.z_tol,
           "total_rel_tol": c.total_rel_tol}, "cases": rows}
    done = [r for r in rows if "skipped" not in r]
    out["summary"] = {m: {"annuli_passed": sum(r[m]["annuli_passed"] for r in done), "annuli": c.n_annuli * len(done),
                          "totals_passed": sum(r[m]["total_pass"] for r in done), "cases": len(done),
                          "max_abs_total_rel_err": max((abs(r[m]["total_rel_err"]) for r in done), default=None)}
                      for m in ("mc_table", *models)}
    for m, v in out["summary"].items():
        ctx.log(f"check summary {m}: {v['annuli_passed']}/{v['annuli']} annuli and {v['totals_passed']}/{v['cases']} "
                f"R_d pass; max |R_d err| {v['max_abs_total_rel_err']}")
    _check_figure(ctx, out, centres, models)
    ctx.write_json("profile_tables_check.json", out)
    return out


def _check_figure(ctx, out, centres, models):
    """Per (g, η): the table's R(r) relative error per albedo′ with the
    reference's 2σ band; last panel: R_d errors of every model."""
    import numpy as np

    from birefjax.viz import figure, savefig

    rows = [r for r in out["cases"] if "skipped" not in r]
    if not rows:
        return
    ge = sorted({(r["g"], r["eta"]) for r in rows})
    fig, axs = figure(1, len(ge) + 1, figsize=(4.8 * (len(ge) + 1), 3.9), squeeze=False, layout="constrained")
    tol = out["criteria"]["rel_tol"]
    for j, (g, eta) in enumerate(ge):
        a = axs[0, j]
        for r in (r for r in rows if (r["g"], r["eta"]) == (g, eta)):
            rel = np.asarray(r["mc_table"]["annulus_rel_err"])
            e = np.minimum(out["criteria"]["z_tol"] * np.asarray(r["mc_annulus_rel_stderr"]), 1.0)
            a.errorbar(centres, rel, e, fmt="o-", ms=3, capsize=2, label=f"α′ = {r['albedo_prime']:g}")
        a.axhspan(-tol, tol, color="0.85", label=f"±{tol:.0%}")
        a.set_xscale("log")
        a.set_ylim(-0.3, 0.3)
        a.set_xlabel("r σt′ (annulus centre)")
        a.set_ylabel("table R(r) / MC − 1 (bars: 2σ of MC)")
        a.set_title(f"g = {g:g}, η = {eta:g}", fontsize=9)
        a.legend(fontsize=6)
    a = axs[0, -1]
    x = np.arange(len(rows))
    for k, m in enumerate(("mc_table", *models)):
        a.plot(x + 0.1 * k, [abs(r[m]["total_rel_err"]) for r in rows], "o", ms=4, label=m)
    a.errorbar(x, [r["mc_total_stderr"] / r["mc_total"] for r in rows], fmt="k_", ms=8, label="MC σ(R_d)/R_d")
    a.axhline(out["criteria"]["total_rel_tol"], color="k", ls=":", label="0.5 %")
    a.set_yscale("log")
    a.set_xticks(x, [f"{r['albedo_prime']:g}\n{r['g']:g}/{r['eta']:g}" for r in rows], fontsize=6)
    a.set_xlabel("case: α′ / (g/η)")
    a.set_ylabel("|R_d model / MC − 1|")
    a.legend(fontsize=6)
    savefig(fig, ctx.path("profile_tables_check.png"), metadata={"experiment": "profile_tables", "part": "check"})
