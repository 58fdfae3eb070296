"""Large Monte Carlo reference runs: R(r), R(x, y) and totals for named cases.

Each case of the config is simulated with :func:`birefjax.montecarlo.simulate_slab`
and saved as ``<name>.npz`` (every ``SlabResult`` field) plus one summary
``mc_reference.json`` (totals with standard errors, the dipole-free numbers a
model is compared with) and a log–log profile plot ``profiles.png``. The
default cases: the MCML standard case (n = 1.4, μa = 0.01, μs = 10 mm⁻¹,
g = 0.9, half-space), the seed's Table II material (σs = 0.7, σt = 0.714 mm⁻¹,
g = 0, n = 1.61) isotropic and birefringent (n_e = 1.64, axis tilted 45°, 30°
beam), and calcite (axis 45°) under the same beam.
"""

import dataclasses
import math

from birefjax.config import ExperimentConfig, param, section


@dataclasses.dataclass(frozen=True)
class RefSection:
    """Photon budget and tally grid shared by every case."""

    n_photons: int = param(1_000_000, doc="photons per case", ge=1)
    r_max: float = param(10.0, doc="outer radius of the profile", unit="mm", gt=0)
    n_radial: int = param(100, doc="annuli of R(r) (uniform in r)", ge=1)
    map_half_width: float = param(3.0, doc="half-width of the surface maps", unit="mm", gt=0)
    map_pixels: int = param(128, doc="pixels per side of the maps", ge=1)
    cases: tuple[str, ...] = param(
        ("mcml_standard", "seed_isotropic", "seed_birefringent", "calcite"),
        doc="case names (see CASES in experiments/mc_reference.py)",
        nonempty=True,
    )


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    reference: RefSection = section(RefSection)

    def validate(self):
        unknown = [c for c in self.reference.cases if c not in CASES]
        if unknown:
            return "reference.cases", f"unknown case(s) {unknown}; known: {sorted(CASES)}"
        return None


SMOKE = {"reference.n_photons": 2000, "reference.n_radial": 20, "reference.map_pixels": 16, "reference.cases": ["seed_isotropic"]}
# one XLA CPU device per core, so the walk's two streams run concurrently
HOST_DEVICES = True

_AXIS_45 = (math.sqrt(0.5), 0.0, -math.sqrt(0.5))  # renderer frame (outward normal +z): 45° into the slab
_MEDIUM = ("sigma_a", "sigma_s", "g", "n_o", "delta_n", "optic_axis")
CASES = {
    "mcml_standard": dict(sigma_a=0.01, sigma_s=10.0, g=0.9, n_o=1.4, thickness=math.inf),
    "seed_isotropic": dict(sigma_a=0.014, sigma_s=0.7, g=0.0, n_o=1.61, thickness=math.inf, incidence_deg=30.0),
    "seed_birefringent": dict(sigma_a=0.014, sigma_s=0.7, g=0.0, n_o=1.61, delta_n=1.64 - 1.61, optic_axis=_AXIS_45, thickness=math.inf,
                              incidence_deg=30.0),
    "calcite": dict(sigma_a=0.014, sigma_s=0.7, g=0.0, n_o=1.658, delta_n=1.486 - 1.658, optic_axis=_AXIS_45, thickness=math.inf,
                    incidence_deg=30.0),
}


def _medium_and_beam(case):
    """A case → (its :class:`~birefjax.medium.Medium`, the other simulate_slab keywords)."""
    from birefjax.medium import Medium

    return Medium(**{k: v for k, v in case.items() if k in _MEDIUM}), {k: v for k, v in case.items() if k not in _MEDIUM}


def run(cfg, ctx):
    import dataclasses as dc
    import time

    import jax
    import numpy as np

    from birefjax.montecarlo import simulate_slab
    from birefjax.viz import figure, savefig

    ref = cfg.reference
    r_edges = np.linspace(0.0, ref.r_max, ref.n_radial + 1)
    key = jax.random.key(cfg.seed)
    summary = {}
    fig, ax = figure(figsize=(6, 4))
    for i, name in enumerate(ref.cases):
        t0 = time.perf_counter()
        medium, beam = _medium_and_beam(CASES[name])
        res = simulate_slab(
            jax.random.fold_in(key, i), medium, n_photons=ref.n_photons, r_edges=r_edges,
            map_half_width=ref.map_half_width, map_pixels=ref.map_pixels, progress=not ctx.quiet and ref.n_photons >= 200_000, **beam,
        )
        wall = time.perf_counter() - t0
        ctx.timings.add(f"{name}.wall_s", wall)
        fields = {f.name: np.asarray(getattr(res, f.name)) for f in dc.fields(res)}
        np.savez_compressed(ctx.path(f"{name}.npz"), **fields)
        summary[name] = {
            "case": {k: (list(v) if isinstance(v, tuple) else v) for k, v in CASES[name].items()},
            **{k: float(getattr(res, k)) for k in (
                "total_reflectance", "total_reflectance_stderr", "total_transmittance", "specular",
                "absorbed", "single_reflectance", "single_reflectance_stderr", "energy_balance", "lost",
            )},
            "n_photons": ref.n_photons,
            "wall_s": wall,
        }
        rc = 0.5 * (r_edges[1:] + r_edges[:-1])
        ok = res.profile_values > 0
        ax.loglog(rc[ok], res.profile_values[ok], label=name)
        ctx.log(f"{name}: R = {res.total_reflectance:.5f} ± {res.total_reflectance_stderr:.5f} ({wall:.1f} s)")
    ax.set_xlabel("r (mm)")
    ax.set_ylabel("R(r) (mm$^{-2}$ per incident photon)")
    ax.legend(fontsize=7)
    savefig(fig, ctx.path("profiles.png"), metadata={"experiment": "mc_reference"})
    ctx.write_json("mc_reference.json", summary)
    return summary
