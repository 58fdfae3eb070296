"""Walk-off and the o/e Fresnel split vs incidence angle and optic-axis tilt.

For each material (calcite via its Sellmeier preset at ``wavelength_nm``, and
the seed's Table II material) this plots

1. the walk-off |ρ| of the refracted e-ray (angle between k̂_e and ŝ_e) and
2. the unpolarised split (T_o, T_e, R) from air, exact and "projected",

against the incidence angle (axis tilted by ``axis_tilt_deg`` from the normal
in the plane of incidence) and against the axis tilt (at
``incidence_deg``). Numbers go to ``optics_demo.json``, figures to PNG.
Command: ``birefjax run configs/optics_demo.toml [--smoke]``.
"""

import dataclasses

from birefjax.config import ExperimentConfig, param, section


@dataclasses.dataclass(frozen=True)
class Sweep:
    """Sweep resolution and fixed angles."""

    n_angles: int = param(91, doc="samples of each sweep", ge=2)
    axis_tilt_deg: float = param(45.0, doc="optic-axis tilt from the normal (incidence sweep)", unit="deg", ge=0, le=90)
    axis_azimuth_deg: float = param(30.0, doc="azimuth of the axis from the plane of incidence", unit="deg")
    incidence_deg: float = param(60.0, doc="incidence angle for the axis-tilt sweep", unit="deg", ge=0, lt=90)
    max_incidence_deg: float = param(89.0, doc="largest incidence angle", unit="deg", gt=0, lt=90)
    wavelength_nm: float = param(589.3, doc="wavelength for the Sellmeier presets", unit="nm", gt=0)


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    sweep: Sweep = section(Sweep)


SMOKE = {"sweep.n_angles": 9}


def _materials(cfg):
    from birefjax.materials import birefringence, indices

    out = {}
    n_o, dn = birefringence("calcite", cfg.sweep.wavelength_nm)
    out["calcite"] = (float(n_o), float(dn))
    n_o, n_e = indices("seed_table2", cfg.sweep.wavelength_nm)
    out["seed_table2"] = (float(n_o), float(n_e) - float(n_o))
    return out


def run(cfg, ctx):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from birefjax.optics import fresnel_split, refract_extraordinary, walkoff_between
    from birefjax.timing import time_jit
    from birefjax.viz import figure, savefig

    s = cfg.sweep
    N = jnp.asarray([0.0, 0.0, 1.0])

    def one(th, tilt, az, n_o, dn):
        d = jnp.stack([jnp.sin(th), jnp.zeros_like(th), jnp.cos(th)])
        c = jnp.stack([jnp.sin(tilt) * jnp.cos(az), jnp.sin(tilt) * jnp.sin(az), jnp.cos(tilt)])
        e = refract_extraordinary(d, N, c, 1.0, n_o, delta_n=dn)
        ex = fresnel_split(d, N, c, 1.0, n_o, delta_n=dn)
        pr = fresnel_split(d, N, c, 1.0, n_o, delta_n=dn, method="projected")
        return jnp.degrees(walkoff_between(e.wave_normal, e.ray)), jnp.stack(list(ex)), jnp.stack(list(pr))

    sweep = jax.jit(jax.vmap(one, in_axes=(0, 0, None, None, None)))
    inc = np.radians(np.linspace(0.0, s.max_incidence_deg, s.n_angles))
    tilt = np.radians(np.linspace(0.0, 90.0, s.n_angles))
    az = np.radians(s.axis_azimuth_deg)
    results = {}
    for name, (n_o, dn) in _materials(cfg).items():
        args_a = (jnp.asarray(inc), jnp.full(inc.shape, np.radians(s.axis_tilt_deg)), jnp.asarray(az), jnp.asarray(n_o), jnp.asarray(dn))
        (wa, exa, pra), c_s, r_s = time_jit(sweep, *args_a, name=f"{name}_incidence", timings=ctx.timings)
        args_t = (jnp.full(tilt.shape, np.radians(s.incidence_deg)), jnp.asarray(tilt), jnp.asarray(az), jnp.asarray(n_o), jnp.asarray(dn))
        wt, ext, prt = sweep(*args_t)
        results[name] = {
            "n_o": n_o, "delta_n": dn,
            "incidence_deg": np.degrees(inc).tolist(), "axis_tilt_deg": np.degrees(tilt).tolist(),
            "walkoff_deg_vs_incidence": np.asarray(wa).tolist(),
            "split_exact_vs_incidence": np.asarray(exa).tolist(),
            "split_projected_vs_incidence": np.asarray(pra).tolist(),
            "walkoff_deg_vs_tilt": np.asarray(wt).tolist(),
            "split_exact_vs_tilt": np.asarray(ext).tolist(),
            "split_projected_vs_tilt": np.asarray(prt).tolist(),
            "max_walkoff_deg": float(max(np.max(wa), np.max(wt))),
            "max_projected_error": float(max(np.max(np.abs(np.asarray(exa) - np.asarray(pra))[:, :2]),
                                             np.max(np.abs(np.asarray(ext) - np.asarray(prt))[:, :2]))),
            "max_energy_error_exact": float(max(np.max(np.abs(np.sum(exa, 1) - 1)), np.max(np.abs(np.sum(ext, 1) - 1)))),
        }
        fig, ax = figure(1, 3, figsize=(13, 3.6))
        ax[0].plot(np.degrees(inc), wa, label="vs incidence")
        ax[0].plot(np.degrees(tilt), wt, label="vs axis tilt")
        ax[0].set(xlabel="angle [deg]", ylabel="|walk-off| [deg]", title=f"{name}: walk-off")
        ax[0].legend()
        for a, x, ex, pr, lab in [(ax[1], np.degrees(inc), exa, pra, "incidence [deg]"), (ax[2], np.degrees(tilt), ext, prt, "axis tilt [deg]")]:
            for k, (nm, col) in enumerate([("T_o", "C0"), ("T_e", "C1"), ("R", "C2")]):
                a.plot(x, np.asarray(ex)[:, k], col, label=f"{nm} exact")
                a.plot(x, np.asarray(pr)[:, k], col + "--", label=f"{nm} projected")
            a.set(xlabel=lab, ylabel="fraction", title=f"{name}: o/e split")
        ax[2].legend(fontsize=7)
        savefig(fig, ctx.path(f"{name}_optics.png"), metadata={"material": name, "n_o": n_o, "delta_n": dn})
        ctx.log(f"{name}: max |walk-off| {results[name]['max_walkoff_deg']:.3f} deg, projected error {results[name]['max_projected_error']:.4f}")
    ctx.write_json("optics_demo.json", results)
    return {k: {kk: v[kk] for kk in ("n_o", "delta_n", "max_walkoff_deg", "max_projected_error", "max_energy_error_exact")} for k, v in results.items()}
