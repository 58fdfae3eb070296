"""Which birefringent diffusion boundary? Candidates against the birefringent slab Monte Carlo.

For each material × optic axis × beam the birefringent slab walk
(:func:`birefjax.montecarlo.simulate_slab` with ``n_o``, ``n_e``,
``optic_axis``; its mode rule at a scattering event is o/e with probability ½,
depolarising) is run twice with the same key: once with the crystal's n_e and
once with n_e = n_o (the isotropic medium of index n_o through the same code
path, so the two runs share their random numbers until the paths part). The
multiple-scattering part (total − once-scattered) of the total R_d and of
R(r) is compared with each candidate boundary model, as the *birefringent
change* (biref − iso, the same for model and MC) and as the absolute far-field
R(r), where diffusion is good.

Candidates (every one times the entry transmittance T_o + T_e of the beam;
η_o = n_o/n_out, η̄_e = ``scatter.effective_extraordinary_index``/n_out,
w_b = T_b/(T_o + T_e) of the actual beam):

- ``mix``: one fluence, η_mix = ½(η_o + η̄_e) (first order in Δn of the
  mode-averaged internal reflectance);
- ``fdr_mix``: one fluence, η* with F_dr(η*) = ½(F_dr(η_o) + F_dr(η̄_e))
  (exact mode average of the internal reflectance);
- ``exact_mix``: one fluence, η* with F_dr(η*) = ½(F_o + F_e), F_b the
  cosine-weighted hemisphere average of the exact internal reflectance
  R_o + R_e of mode b (``optics.fresnel_exit``, eigen-polarisation, mode
  conversion included; 48 × 48 Gauss–Legendre × midpoint nodes);
- ``half``: ½ R(η_o) + ½ R(η̄_e) (two diffusions, equal shares);
- ``entry_split``: w_o R(η_o) + w_e R(η̄_e) (two polarisation-keeping diffusions);
- ``principal``: w_o R(η_o) + w_e R(n_e/n_out) (the former beam-spot slices).

The library's one model (``scatter.boundary_modes``, default mixing) is
reported as ``library`` (it equals ``mix``). Results:
``papers/birefringent-multiple-scattering.md``.

``[transport]`` (``transport.n_photons > 0``): the library's boundary model
with each registered profile (the Monte Carlo tables ``"mc_table"`` and the
dipole by default) against one birefringent walk per case: R(r) of the
multiple-scattering part and its R_d for each mixing, and the surface map
(``render.beam_spot_maps``, total and multiple) → ``boundary_models_transport.json``,
``boundary_models_transport.png``. ``boundary.enabled = false`` runs only it.
"""

import dataclasses
import math

from birefjax.config import ExperimentConfig, param, section


@dataclasses.dataclass(frozen=True)
class BoundarySection:
    """Monte Carlo budget, tally grid and the cases."""

    n_photons: int = param(16_000, doc="photons per Monte Carlo run (split into n_batches; two runs each)", ge=1)
    n_batches: int = param(4, doc="independent key batches per run; the change's standard error is their spread", ge=2)
    r_max: float = param(12.0, doc="outer radius of the profile", unit="mm", gt=0)
    n_radial: int = param(24, doc="annuli of R(r) (uniform in r)", ge=2)
    far_r: float = param(4.0, doc="R(r) at r >= far_r counts as far field", unit="mm", ge=0)
    profile: str = param("better_dipole", doc="registered diffusion profile of every candidate")
    materials: tuple[str, ...] = param(("seed_table2", "calcite"), doc="birefjax.materials crystal names", nonempty=True)
    wavelength_nm: float = param(589.0, doc="wavelength for dispersive crystals", unit="nm", gt=0)
    axes: tuple[str, ...] = param(("normal", "tilt45", "surface"), doc="optic axes: normal, tilt45 (x-z plane), surface (+x)", nonempty=True)
    incidence_deg: tuple[float, ...] = param((0.0, 45.0), doc="beam polar angles (x-z plane)", nonempty=True)
    sigma_a: float = param(0.014, doc="absorption (seed Table II)", unit="mm^-1", ge=0)
    sigma_s: float = param(0.7, doc="scattering (seed Table II)", unit="mm^-1", gt=0)
    enabled: bool = param(True, doc="run the candidate comparison (false: only [transport])")


@dataclasses.dataclass(frozen=True)
class TransportSection:
    """The library's boundary model with each profile (the Monte Carlo tables
    "mc_table" among them) against the birefringent slab Monte Carlo: R(r)
    and the surface map, for the materials, axes and beams of [boundary]."""

    n_photons: int = param(0, doc="photons per case of the birefringent slab walk (0: off)", ge=0)
    profiles: tuple[str, ...] = param(("mc_table", "dipole"), doc="registered profiles put through the boundary model", nonempty=True)
    mixings: tuple[str, ...] = param(("depolarized", "independent"), doc="boundary-model mixings for R(r) (the map uses the library default, depolarized)", nonempty=True)
    r_max: float = param(10.0, doc="outer radius of R(r)", unit="mm", gt=0)
    n_radial: int = param(20, doc="annuli of R(r) (uniform in r)", ge=2)
    half_width: float = param(5.0, doc="the surface map covers [-h, h]²", unit="mm", gt=0)
    map_pixels: int = param(40, doc="map pixels per side", ge=2)
    supersample: int = param(2, doc="model sub-pixel points per side", ge=1)
    samples: int = param(16, doc="quadrature samples along each refracted beam (single scattering)", ge=1)
    resolved_rel: float = param(0.05, doc="annuli / pixels whose MC relative error is at most this enter the max and rms errors", gt=0)
    rel_tol: float = param(0.02, doc="an annulus passes when |model − MC| <= max(rel_tol·MC, 2σ_MC)", gt=0)
    batch: int = param(1024, doc="photon lanes per stream of the walk", ge=1)

    def validate(self):
        from birefjax.scatter import MIXINGS

        bad = [m for m in self.mixings if m not in MIXINGS]
        if bad:
            return "mixings", f"unknown mixing(s) {bad}; known: {list(MIXINGS)}"
        return None


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    boundary: BoundarySection = section(BoundarySection)
    transport: TransportSection = section(TransportSection)

    def validate(self):
        bad = [a for a in self.boundary.axes if a not in AXES]
        if bad:
            return "boundary.axes", f"unknown axis name(s) {bad}; known: {sorted(AXES)}"
        return None


SMOKE = {"transport.n_photons": 1000, "transport.profiles": ["dipole"], "transport.n_radial": 6, "transport.map_pixels": 4,
         "transport.supersample": 1, "transport.samples": 4,
         "boundary.n_photons": 2000, "boundary.n_batches": 2, "boundary.n_radial": 6, "boundary.materials": ["seed_table2"], "boundary.axes": ["tilt45"], "boundary.incidence_deg": [45.0]}
HOST_DEVICES = True

AXES = {"normal": (0.0, 0.0, 1.0), "tilt45": (math.sqrt(0.5), 0.0, math.sqrt(0.5)), "surface": (1.0, 0.0, 0.0)}
CANDIDATES = ("mix", "fdr_mix", "exact_mix", "half", "entry_split", "principal")


def _candidate_modes(name, n_o, delta_n, axis, n_out, T_o, T_e):
    """(etas, weights) of one candidate (weights sum to 1)."""
    import jax.numpy as jnp

    from birefjax import scatter

    eta_o = n_o / n_out
    eta_e = scatter.effective_extraordinary_index(n_o, delta_n, jnp.asarray(axis), jnp.asarray([0.0, 0.0, 1.0])) / n_out
    w_o, w_e = T_o / (T_o + T_e), T_e / (T_o + T_e)
    if name == "mix":
        return [0.5 * (eta_o + eta_e)], [1.0]
    if name == "fdr_mix":
        target = 0.5 * (scatter.fdr_exact(eta_o) + scatter.fdr_exact(eta_e))
        lo, hi = min(float(eta_o), float(eta_e)), max(float(eta_o), float(eta_e))
        for _ in range(50):  # F_dr increases with η above 1: bisection
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if float(scatter.fdr_exact(mid)) < float(target) else (lo, mid)
        return [0.5 * (lo + hi)], [1.0]
    if name == "exact_mix":
        nz = (0.0, 0.0, 1.0)
        f_o, f_e = (float(f) for f in scatter.internal_diffuse_reflectance(n_o, delta_n, axis, nz, n_out))
        f_iso = 0.5 * sum(float(f) for f in scatter.internal_diffuse_reflectance(n_o, 0.0, axis, nz, n_out))
        # quadrature bias removed: at Δn = 0 the target is F_dr(η_o) exactly
        target = float(scatter.fdr_exact(eta_o)) + 0.5 * (f_o + f_e) - f_iso
        lo, hi = 1.0, 3.0
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if float(scatter.fdr_exact(mid)) < target else (lo, mid)
        return [0.5 * (lo + hi)], [1.0]
    if name == "half":
        return [eta_o, eta_e], [0.5, 0.5]
    if name == "entry_split":
        return [eta_o, eta_e], [w_o, w_e]
    if name == "principal":
        return [eta_o, (n_o + delta_n) / n_out], [w_o, w_e]
    raise ValueError(name)


def run(cfg, ctx):
    b = cfg.boundary
    out = {}
    if b.enabled:
        out = _candidates(cfg, ctx)
    if cfg.transport.n_photons > 0:
        out["transport"] = _transport(cfg, ctx)
        ctx.write_json("boundary_models_transport.json", out["transport"])
    return out


def _candidates(cfg, ctx):
    """The candidate boundaries' birefringent change against the MC (module docstring)."""
    import time

    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax import optics, scatter
    from birefjax.materials import birefringence
    from birefjax.medium import Medium
    from birefjax.montecarlo import simulate_slab
    from birefjax.optics.frame import beam_direction, to_walk_frame
    from birefjax.scene import annulus_means, chi2_per_bin
    from birefjax.viz import figure, savefig

    b = cfg.boundary
    f_prof = scatter.profile(b.profile)
    r_edges = np.linspace(0.0, b.r_max, b.n_radial + 1)
    rc = 0.5 * (r_edges[1:] + r_edges[:-1])
    far = rc >= b.far_r
    key = jax.random.key(cfg.seed)
    sa, ss = b.sigma_a, b.sigma_s
    candidates = [*CANDIDATES, "library"]
    results = {}
    fig, axs = figure(1, 2, figsize=(10, 4))
    for im, mat in enumerate(b.materials):
        n_o, dn = (float(v) for v in birefringence(mat, b.wavelength_nm))
        for ib, inc in enumerate(b.incidence_deg):
            th = math.radians(inc)
            d_in = to_walk_frame(beam_direction(th))  # the walk's frame, as AXES
            nz = jnp.asarray([0.0, 0.0, 1.0])
            for ia, axis_name in enumerate(b.axes):
                axis = AXES[axis_name]
                case = f"{mat}/{axis_name}/{inc:g}deg"
                k = jax.random.fold_in(key, 1000 * im + 100 * ib + ia)
                # AXES are in the walk's frame (z into the slab); the Medium takes the renderer's
                slab = lambda n_e, axis=axis, n_o=n_o: Medium(sa, ss, 0.0, n_o=n_o, delta_n=n_e - n_o, optic_axis=to_walk_frame(axis))
                common = dict(n_photons=b.n_photons // b.n_batches, birefringent=True, thickness=math.inf,
                              r_edges=r_edges, incidence_deg=inc, map_pixels=4, progress=False)
                ms = lambda m: (m.total_reflectance - m.single_reflectance, m.profile_values - m.single_profile_values)
                batches = []
                t0 = time.perf_counter()
                for j in range(b.n_batches):  # same key for both runs of a batch: correlated noise
                    kj = jax.random.fold_in(k, j)
                    batches.append((ms(simulate_slab(kj, slab(n_o + dn), **common)), ms(simulate_slab(kj, slab(n_o), **common))))
                ctx.timings.add(f"{case}.mc_wall_s", time.perf_counter() - t0)
                Rb = float(np.mean([x[0][0] for x in batches]))
                Ri = float(np.mean([x[1][0] for x in batches]))
                pb = np.mean([x[0][1] for x in batches], axis=0)
                pi = np.mean([x[1][1] for x in batches], axis=0)
                nb = b.n_batches
                err_tot = float(np.std([x[0][0] - x[1][0] for x in batches], ddof=1) / math.sqrt(nb))
                err_prof = np.std([x[0][1] - x[1][1] for x in batches], axis=0, ddof=1) / math.sqrt(nb)
                err_abs = np.std([x[0][1] for x in batches], axis=0, ddof=1) / math.sqrt(nb)
                sp_b = optics.fresnel_split(d_in, nz, jnp.asarray(axis), 1.0, n_o, delta_n=dn)
                sp_i = optics.fresnel_split(d_in, nz, jnp.asarray(axis), 1.0, n_o, delta_n=0.0)
                T_b, T_i = float(sp_b.T_o + sp_b.T_e), float(sp_i.T_o + sp_i.T_e)
                iso_tot = T_i * float(scatter.profile_total(b.profile, sa, ss, n_o))
                iso_prof = T_i * annulus_means(lambda r, n=n_o: f_prof(jnp.asarray(r), sa, ss, n), r_edges)
                row = {"n_o": n_o, "delta_n": dn, "T_biref": T_b, "T_iso": T_i,
                       "mc": {"ms_total_biref": Rb, "ms_total_iso": Ri, "change": Rb - Ri, "change_stderr": err_tot},
                       "models": {}}
                for cand in candidates:
                    if cand == "library":
                        m = scatter.boundary_modes(n_o, dn, jnp.asarray(axis), nz, 1.0, T_o=sp_b.T_o, T_e=sp_b.T_e)
                        etas, ws = list(np.asarray(m.eta)), list(np.asarray(m.weight))
                    else:
                        etas, ws = _candidate_modes(cand, n_o, dn, axis, 1.0, float(sp_b.T_o), float(sp_b.T_e))
                    tot = T_b * sum(float(w) * float(scatter.profile_total(b.profile, sa, ss, e)) for e, w in zip(etas, ws, strict=True))
                    prof = T_b * sum(float(w) * annulus_means(lambda r, e=e: f_prof(jnp.asarray(r), sa, ss, e), r_edges) for e, w in zip(etas, ws, strict=True))
                    chi2 = chi2_per_bin(prof - iso_prof, pb - pi, err_prof)
                    row["models"][cand] = {
                        "etas": [float(e) for e in etas], "weights": [float(w) for w in ws],
                        "ms_total": tot, "change": tot - iso_tot, "change_minus_mc": (tot - iso_tot) - (Rb - Ri),
                        "profile_change_chi2_per_bin": chi2,
                        "far_rel_err": float(np.mean(prof[far] / pb[far] - 1)) if far.any() else float("nan"),
                        "far_rel_err_mc_stderr": float(np.mean(err_abs[far] / pb[far])) if far.any() else float("nan"),
                    }
                results[case] = row
                ctx.write_json("boundary_models_partial.json", {"cases": results})  # survives an interrupted run
                ctx.log(f"{case}: MC change {Rb - Ri:+.5f} ± {err_tot:.5f} | " + " ".join(
                    f"{c} {row['models'][c]['change']:+.5f}" for c in candidates))
                if axis_name == b.axes[0] and ib == 0:
                    axs[im % 2].errorbar(rc, pb - pi, err_prof, fmt=".", label=f"MC {case}")
                    for cand in candidates:
                        e_, w_ = row["models"][cand]["etas"], row["models"][cand]["weights"]
                        prof = T_b * sum(w * annulus_means(lambda r, e=e: f_prof(jnp.asarray(r), sa, ss, e), r_edges) for e, w in zip(e_, w_, strict=True))
                        axs[im % 2].plot(rc, prof - iso_prof, label=cand)
                    axs[im % 2].set_title(case, fontsize=8)
    # summary: rms over cases of (model change − MC change), in units of the MC change bound
    summary = {}
    for cand in candidates:
        d = np.array([results[c]["models"][cand]["change_minus_mc"] for c in results])
        s = np.array([results[c]["mc"]["change_stderr"] for c in results])
        summary[cand] = {"rms_change_error": float(np.sqrt(np.mean(d**2))), "rms_z": float(np.sqrt(np.mean((d / s) ** 2))),
                         "mean_profile_chi2_per_bin": float(np.mean([results[c]["models"][cand]["profile_change_chi2_per_bin"] for c in results])),
                         "mean_far_rel_err": float(np.mean([results[c]["models"][cand]["far_rel_err"] for c in results]))}
        ctx.log(f"{cand}: rms(change − MC) = {summary[cand]['rms_change_error']:.2e}, rms z {summary[cand]['rms_z']:.2f}, "
                f"profile χ²/bin {summary[cand]['mean_profile_chi2_per_bin']:.2f}, far R(r) {summary[cand]['mean_far_rel_err']:+.3f}")
    for ax in axs:
        ax.set_xlabel("r (mm)")
        ax.set_ylabel("ΔR(r) biref − iso (mm$^{-2}$)")
        ax.legend(fontsize=6)
    savefig(fig, ctx.path("boundary_models.png"), metadata={"experiment": "boundary_models"})
    out = {"cases": results, "summary": summary, "profile": b.profile, "n_photons": b.n_photons}
    ctx.write_json("boundary_models.json", out)
    return out


def _transport(cfg, ctx):
    """The library's boundary model (``scatter.boundary_modes``) with each
    registered profile against the birefringent slab walk (one run per
    case, its own key): R(r) of the multiple-scattering part (MC: total −
    once scattered; model: (T_o + T_e)·Σ_k w_k R(r; η_k), annulus means) and
    its total R_d, for every mixing; the surface map (total and multiple,
    ``render.beam_spot_maps`` with the profile, depolarised model, the exact
    birefringent single scattering) as rel. L2 and as max |rel. err| over the
    pixels the MC resolves. MC frame: z into the slab (the map model's
    optic axis is (c_x, c_y, −c_z))."""
    import time

    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax import optics, scatter
    from birefjax.materials import birefringence
    from birefjax.medium import Medium
    from birefjax.montecarlo import simulate_slab
    from birefjax.optics.frame import beam_direction, map_edges, to_walk_frame
    from birefjax.render import RenderSettings, beam_spot_maps
    from birefjax.scene import annulus_means, profile_agreement, rel_l2

    b, t = cfg.boundary, cfg.transport
    sa, ss = b.sigma_a, b.sigma_s
    r_edges = np.linspace(0.0, t.r_max, t.n_radial + 1)
    rc = 0.5 * (r_edges[1:] + r_edges[:-1])
    px = map_edges(t.half_width, t.map_pixels)  # the MC's map bins
    pc = jnp.asarray(0.5 * (px[1:] + px[:-1]))
    nz = jnp.asarray([0.0, 0.0, 1.0])
    key = jax.random.fold_in(jax.random.key(cfg.seed), 7)
    cases, panels = {}, {}
    for im, mat in enumerate(b.materials):
        n_o, dn = (float(v) for v in birefringence(mat, b.wavelength_nm))
        for ib, inc in enumerate(b.incidence_deg):
            th = math.radians(inc)
            d_mc = to_walk_frame(beam_direction(th))
            for ia, axis_name in enumerate(b.axes):
                axis = AXES[axis_name]
                case = f"{mat}/{axis_name}/{inc:g}deg"
                ax_model = to_walk_frame(jnp.asarray(axis))  # AXES: walk frame → renderer frame
                med = Medium.from_reduced(sa, ss, 0.0, n_o=n_o, delta_n=dn, optic_axis=ax_model, n_outside=1.0)
                t0 = time.perf_counter()
                mc = simulate_slab(jax.random.fold_in(key, 1000 * im + 100 * ib + ia), med, n_photons=t.n_photons, birefringent=True,
                                   thickness=math.inf, r_edges=r_edges, incidence_deg=inc, map_half_width=t.half_width,
                                   map_pixels=t.map_pixels, batch=t.batch, progress=False)
                ctx.timings.add("transport.mc_s", time.perf_counter() - t0)
                ms = mc.profile_values - mc.single_profile_values
                ms_e = np.hypot(mc.profile_errors, mc.single_profile_errors)  # bound (the parts are correlated)
                ms_tot = float(mc.total_reflectance - mc.single_reflectance)
                ms_tot_e = float(np.hypot(mc.total_reflectance_stderr, mc.single_reflectance_stderr))
                res = ms_e <= t.resolved_rel * np.abs(ms)
                maps_mc = {"total": mc.surface_map, "multiple": mc.surface_map - mc.single_surface_map}
                maps_e = {"total": mc.surface_map_errors, "multiple": np.hypot(mc.surface_map_errors, mc.single_surface_map_errors)}
                sp = optics.fresnel_split(d_mc, nz, jnp.asarray(axis), 1.0, n_o, delta_n=dn)
                T = float(sp.T_o + sp.T_e)
                row = {"n_o": n_o, "delta_n": dn, "T_entry": T, "n_photons": t.n_photons, "mc_ms_total": ms_tot,
                       "mc_ms_total_stderr": ms_tot_e, "mc_resolved_annuli": int(res.sum()),
                       "mc_map_noise_rel_l2": {k: float(np.linalg.norm(maps_e[k]) / np.linalg.norm(maps_mc[k])) for k in maps_mc},
                       "profiles": {}}
                d_model = beam_direction(th)
                for prof_name in t.profiles:
                    f = scatter.profile(prof_name)
                    prow = {}
                    for mixing in t.mixings:
                        modes = scatter.boundary_modes(n_o, dn, jnp.asarray(axis), nz, 1.0, T_o=sp.T_o, T_e=sp.T_e, mixing=mixing)
                        fm = lambda r, modes=modes, f=f: scatter.modes_profile(f, jnp.asarray(r), sa, ss, modes)
                        model = T * annulus_means(fm, r_edges)
                        tot = T * float(scatter.modes_total(prof_name, sa, ss, modes))
                        a = profile_agreement(model, ms, ms_e, resolved=res, rel_tol=t.rel_tol, z_tol=2.0)
                        prow[mixing] = {"etas": np.asarray(modes.eta).tolist(), "weights": np.asarray(modes.weight).tolist(),
                                        "profile_rel_err": a["rel_err"], "max_abs_rel_err_resolved": a["resolved_max_abs_rel_err"],
                                        "rms_rel_err_resolved": a["resolved_rms_rel_err"], "rms_z_resolved": a["resolved_rms_z"],
                                        "annuli_passed": a["n_passed"], "annuli": a["n_bins"],
                                        "ms_total": tot, "ms_total_rel_err": tot / ms_tot - 1, "ms_total_z": (tot - ms_tot) / ms_tot_e}
                        if mixing == t.mixings[0]:
                            prow[mixing]["profile"] = model.tolist()
                    st = RenderSettings(samples_per_ray=t.samples, profile=prof_name)
                    t1 = time.perf_counter()
                    maps = beam_spot_maps(d_model, med, pc, pc, st, supersample=t.supersample)
                    ctx.timings.add(f"transport.map_{prof_name}_s", time.perf_counter() - t1)
                    mrow = {}
                    for k in ("total", "multiple"):
                        mod = np.asarray(maps[k], np.float64)
                        good = maps_e[k] <= t.resolved_rel * np.abs(maps_mc[k])
                        mrel = mod / np.where(good, maps_mc[k], 1.0) - 1
                        mrow[k] = {"rel_l2": rel_l2(mod, maps_mc[k]), "resolved_pixels": int(good.sum()),
                                   "max_abs_rel_err_resolved": float(np.max(np.abs(mrel[good]), initial=0.0)),
                                   "rms_rel_err_resolved": float(np.sqrt(np.mean(mrel[good] ** 2))) if good.any() else None}
                    prow["map"] = mrow
                    row["profiles"][prof_name] = prow
                    if axis_name == b.axes[-1 if len(b.axes) < 2 else 1] and ib == len(b.incidence_deg) - 1:
                        panels.setdefault(case, {"mc": maps_mc["total"], "err": maps_e["total"]})[prof_name] = np.asarray(maps["total"], np.float64)
                row["mc_ms_profile"], row["mc_ms_profile_err"] = ms.tolist(), ms_e.tolist()
                cases[case] = row
                m0 = t.mixings[0]
                ctx.log(f"transport {case}: R(r) ms max|rel err| on {int(res.sum())} resolved annuli / map total rel L2 (MC noise "
                        f"{row['mc_map_noise_rel_l2']['total']:.3f}): " + "; ".join(
                            f"{p} {row['profiles'][p][m0]['max_abs_rel_err_resolved']:.3f} / {row['profiles'][p]['map']['total']['rel_l2']:.3f}"
                            f" (R_d ms {row['profiles'][p][m0]['ms_total_rel_err']:+.4f})" for p in t.profiles))
                ctx.write_json("boundary_models_transport_partial.json", {"cases": cases})
    summary = {}
    for p in t.profiles:
        for mixing in t.mixings:
            v = [c["profiles"][p][mixing] for c in cases.values()]
            summary[f"{p}/{mixing}"] = {
                "max_abs_rel_err_resolved": max(x["max_abs_rel_err_resolved"] for x in v),
                "mean_rms_rel_err_resolved": float(np.mean([x["rms_rel_err_resolved"] or 0.0 for x in v])),
                "annuli_passed": sum(x["annuli_passed"] for x in v), "annuli": sum(x["annuli"] for x in v),
                "max_abs_ms_total_rel_err": max(abs(x["ms_total_rel_err"]) for x in v)}
        mp = [c["profiles"][p]["map"] for c in cases.values()]
        summary[f"{p}/map"] = {k: {"mean_rel_l2": float(np.mean([x[k]["rel_l2"] for x in mp])),
                                   "max_rel_l2": max(x[k]["rel_l2"] for x in mp)} for k in ("total", "multiple")}
    summary["mc_map_noise_rel_l2_mean"] = {k: float(np.mean([c["mc_map_noise_rel_l2"][k] for c in cases.values()])) for k in ("total", "multiple")}
    for k, v in summary.items():
        ctx.log(f"transport summary {k}: {v}")
    _transport_figure(ctx, cfg, cases, panels, rc, px)
    return {"cases": cases, "summary": summary, "r_edges_mm": r_edges.tolist(), "map_edges_mm": px.tolist(),
            "sigma_a": sa, "sigma_s": ss, "g": 0.0}


def _transport_figure(ctx, cfg, cases, panels, rc, px):
    """Row per material: R(r) multiple part model/MC − 1 for every case; MC
    total map; (model − MC)/MC maps per profile."""
    import numpy as np

    from birefjax.viz import figure, savefig

    t = cfg.transport
    mats = cfg.boundary.materials
    ncol = 2 + len(t.profiles)
    fig, axs = figure(len(mats), ncol, figsize=(4.6 * ncol, 3.9 * len(mats)), squeeze=False, layout="constrained")
    ext = (px[0], px[-1], px[0], px[-1])
    m0 = t.mixings[0]
    for i, mat in enumerate(mats):
        a = axs[i, 0]
        for case, row in cases.items():
            if not case.startswith(mat + "/"):
                continue
            ms, e = np.asarray(row["mc_ms_profile"]), np.asarray(row["mc_ms_profile_err"])
            for j, p in enumerate(t.profiles):
                rel = np.asarray(row["profiles"][p][m0]["profile_rel_err"])
                a.plot(rc, rel, ["-", "--", ":", "-."][j % 4], label=f"{p} {case.split('/', 1)[1]}")
            a.fill_between(rc, -2 * e / np.abs(ms), 2 * e / np.abs(ms), color="0.9")
        a.axhline(0, color="k", lw=0.5)
        a.set_ylim(-0.6, 0.6)
        a.set_xlabel("r (mm)")
        a.set_ylabel(f"R_ms(r) model / MC − 1 ({m0}; grey: 2σ MC)")
        a.set_title(f"{mat}: multiple scattering R(r)", fontsize=9)
        a.legend(fontsize=5, ncol=2)
        case = next((c for c in panels if c.startswith(mat + "/")), None)
        if case is None:
            continue
        pan = panels[case]
        mc = pan["mc"]
        im = axs[i, 1].imshow(np.log10(np.maximum(mc, 1e-12)), extent=ext, origin="lower", cmap="magma",
                              vmin=np.log10(max(mc.max(), 1e-12)) - 4)
        fig.colorbar(im, ax=axs[i, 1], fraction=0.046)
        axs[i, 1].set_title(f"{case}: MC log10 R(x, y) (mm⁻²)", fontsize=8)
        for j, p in enumerate(t.profiles):
            if p not in pan:
                continue
            rel = np.where(pan["err"] <= 0.2 * np.abs(mc), pan[p] / np.where(mc > 0, mc, 1.0) - 1, np.nan)
            im = axs[i, 2 + j].imshow(rel, extent=ext, origin="lower", cmap="RdBu_r", vmin=-0.5, vmax=0.5)
            fig.colorbar(im, ax=axs[i, 2 + j], fraction=0.046)
            axs[i, 2 + j].set_title(f"{case}: {p} total map / MC − 1", fontsize=8)
        for j in range(1, ncol):
            axs[i, j].set_xlabel("x (mm), beam towards +x")
            axs[i, j].set_ylabel("y (mm)")
    savefig(fig, ctx.path("boundary_models_transport.png"), metadata={"experiment": "boundary_models", "part": "transport"})
