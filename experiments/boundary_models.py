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


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    boundary: BoundarySection = section(BoundarySection)

    def validate(self):
        bad = [a for a in self.boundary.axes if a not in AXES]
        if bad:
            return "boundary.axes", f"unknown axis name(s) {bad}; known: {sorted(AXES)}"
        return None


SMOKE = {"boundary.n_photons": 2000, "boundary.n_batches": 2, "boundary.n_radial": 6, "boundary.materials": ["seed_table2"], "boundary.axes": ["tilt45"], "boundary.incidence_deg": [45.0]}
HOST_DEVICES = True

AXES = {"normal": (0.0, 0.0, 1.0), "tilt45": (math.sqrt(0.5), 0.0, math.sqrt(0.5)), "surface": (1.0, 0.0, 0.0)}
CANDIDATES = ("mix", "fdr_mix", "exact_mix", "half", "entry_split", "principal")


def _exact_fdr_modes(n_o, delta_n, axis, n_out, n_nodes=48):
    """(F_o, F_e): (1/π)∫_H (R_o + R_e)(ŝ) μ dω of an internal o / e wave with ray ŝ (fresnel_exit)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax import optics

    x, w = np.polynomial.legendre.leggauss(n_nodes)
    mu, wmu = 0.5 * (x + 1), 0.5 * w
    phi = (np.arange(n_nodes) + 0.5) * 2 * np.pi / n_nodes
    M, P = np.meshgrid(mu, phi, indexing="ij")
    W = np.outer(wmu, np.full(n_nodes, 2 * np.pi / n_nodes)).ravel()
    st = np.sqrt(1 - M.ravel() ** 2)
    rays = jnp.asarray(np.stack([st * np.cos(P.ravel()), st * np.sin(P.ravel()), M.ravel()], axis=1))
    N = jnp.asarray([0.0, 0.0, 1.0])
    c = jnp.asarray(axis)

    def F(mode):
        ex = jax.vmap(lambda s_: optics.fresnel_exit(s_, N, c, n_o, None, n_out, mode, delta_n=delta_n))(rays)
        return float(jnp.sum(W * M.ravel() * (ex.R_o + ex.R_e)) / np.pi)

    return F("o"), F("e")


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
        f_o, f_e = _exact_fdr_modes(n_o, delta_n, axis, n_out)
        f_iso = 0.5 * sum(_exact_fdr_modes(n_o, 0.0, axis, n_out))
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


def _annulus_mean(f, r_edges):
    """Area-weighted mean of f(r) over each annulus (8-point Gauss–Legendre in r)."""
    import numpy as np

    x, w = np.polynomial.legendre.leggauss(8)
    a, b = r_edges[:-1, None], r_edges[1:, None]
    r = 0.5 * (b - a) * (x + 1) + a
    vals = np.asarray(f(r.ravel())).reshape(r.shape)
    num = np.sum(0.5 * (b - a) * w * r * vals, axis=1)
    return num / (0.5 * (b[:, 0] ** 2 - a[:, 0] ** 2))


def run(cfg, ctx):
    import time

    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax import optics, scatter
    from birefjax.materials import birefringence
    from birefjax.montecarlo import simulate_slab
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
            d_in = jnp.asarray([math.sin(th), 0.0, math.cos(th)])
            nz = jnp.asarray([0.0, 0.0, 1.0])
            for ia, axis_name in enumerate(b.axes):
                axis = AXES[axis_name]
                case = f"{mat}/{axis_name}/{inc:g}deg"
                k = jax.random.fold_in(key, 1000 * im + 100 * ib + ia)
                common = dict(n_photons=b.n_photons // b.n_batches, sigma_a=sa, sigma_s=ss, g=0.0, eta=n_o, thickness=math.inf,
                              r_edges=r_edges, incidence_deg=inc, optic_axis=axis, n_o=n_o, map_pixels=4, progress=False)
                ms = lambda m: (m.total_reflectance - m.single_reflectance, m.profile_values - m.single_profile_values)
                batches = []
                t0 = time.perf_counter()
                for j in range(b.n_batches):  # same key for both runs of a batch: correlated noise
                    kj = jax.random.fold_in(k, j)
                    batches.append((ms(simulate_slab(kj, n_e=n_o + dn, **common)), ms(simulate_slab(kj, n_e=n_o, **common))))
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
                iso_prof = T_i * _annulus_mean(lambda r, n=n_o: f_prof(jnp.asarray(r), sa, ss, n), r_edges)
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
                    prof = T_b * sum(float(w) * _annulus_mean(lambda r, e=e: f_prof(jnp.asarray(r), sa, ss, e), r_edges) for e, w in zip(etas, ws, strict=True))
                    dprof = (prof - iso_prof) - (pb - pi)
                    ok = err_prof > 0
                    chi2 = float(np.mean((dprof[ok] / err_prof[ok]) ** 2)) if ok.any() else float("nan")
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
                        prof = T_b * sum(w * _annulus_mean(lambda r, e=e: f_prof(jnp.asarray(r), sa, ss, e), r_edges) for e, w in zip(e_, w_, strict=True))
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
