r"""What the renderer predicts for a plate under a normal pencil beam.

The renderer's gather joins an entry and an exit point by their Euclidean
distance, so for a wall of thickness d it lights the far face with the
semi-infinite profile at $\sqrt{\rho^2 + d^2}$:

$R = T_{in}\,c\int_0^\infty R_d(\rho)\,2\pi\rho\,d\rho$,
$T = T_{in}\,c\int_0^\infty R_d(\sqrt{\rho^2 + d^2})\,2\pi\rho\,d\rho$,

with $T_{in} = 1 - R_F(0)$ the normal-incidence Fresnel transmittance
(:func:`birefjax.optics.fresnel_dielectric`), $c$ the exit law's
normalisation (:func:`birefjax.render.exit_law_norm`) and $R_d$ the
registered profile at η = n_o / n_outside (:func:`birefjax.render.resolve_profile`).
The plate Monte Carlo (``experiments/mesh_truth.py``) measures how far this
view is from the truth.
"""

import numpy as np

__all__ = ["plate_prediction"]


def plate_prediction(medium, thickness, profile="dipole", *, rho_max=400.0, n_rho=6000):
    """``(R, T)``: the renderer's lit-face reflectance and far-face
    transmittance (per incident photon) of a plate of ``thickness`` (mm) of
    the grey ``medium`` under a normal pencil beam (module docstring).
    Trapezoid rule in ρ on [0] ∪ geomspace(1e-5, ``rho_max``, ``n_rho``) mm."""
    import jax.numpy as jnp

    from ..optics import fresnel_dielectric
    from ..render import exit_law_norm, resolve_profile

    v = lambda name: float(np.asarray(getattr(medium, name), np.float64).reshape(()))
    eta = v("n_o") / v("n_outside")
    sa, g = v("sigma_a"), v("g")
    sp = v("sigma_s") * (1 - g)
    rho = np.concatenate([[0.0], np.geomspace(1e-5, float(rho_max), int(n_rho))])
    prof = resolve_profile(profile)
    f = lambda r: np.asarray(prof(jnp.asarray(r), sa, sp, eta, g=g), np.float64)
    t_in = 1 - float(fresnel_dielectric(1.0, 1.0, eta).R)
    c = float(exit_law_norm(medium.with_indices(medium.n_o, 0.0), jnp.asarray([[0.0, 0.0, 1.0]]), birefringent=False)[0])
    integ = lambda vals: float(np.trapezoid(vals * 2 * np.pi * rho, rho))
    d = float(thickness)
    return t_in * c * integ(f(rho)), t_in * c * integ(f(np.sqrt(rho**2 + d * d)))
