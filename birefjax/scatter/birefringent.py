r"""Multiple scattering in a uniaxial medium: a diffusion model with a boundary term per mode.

The seed paper (Gao & Xiao, section V) leaves birefringent multiple scattering
as future work. This module is our model; the derivation is in
``papers/birefringent-multiple-scattering.md``. Summary:

The boundary model itself (per-mode indices and weights) is
:mod:`birefjax.scatter.boundary`, shared with the renderer and the fits;
this module turns it into a profile, its total and a BSSRDF.

1. Inside the medium the transport coefficients (σa, σs′) are those of the
   host; the index anisotropy only changes how the *boundary* reflects the
   diffuse flux and how light crosses it.
2. Each internal mode b ∈ {o, e} meets the boundary with its own index: the
   o-wave with n_o, the e-wave with n(θ) (θ = angle between its wave normal and
   the optic axis). We give the e-mode the *effective index*
   $\bar n_e = \frac1\pi\int_{H} n(\theta(\omega))\,\cos\theta_\omega\,d\omega$,
   the cosine-weighted average over the internal hemisphere of directions that
   reach the boundary (what a diffuse flux samples), evaluated by quadrature
   for the actual optic axis and surface normal. Each mode then has its own
   boundary coefficient $A_b = A(\eta_b)$, $\eta_b = n_b/n_{outside}$.
3. Two limits of mode mixing (``mixing``, static):

   - ``"depolarized"`` (default): scattering randomises polarisation, so after a
     few events the diffuse radiance is shared equally by both modes and there
     is one fluence. Its partial-current boundary condition uses the
     mode-averaged internal reflectance $\tfrac12(F_{dr}(\eta_o)+F_{dr}(\eta_e))$;
     to first order in Δn this is $F_{dr}(\eta_{mix})$ with
     $\eta_{mix} = \tfrac12(\eta_o + \eta_e)$, which we use so that every
     registered profile (dipole, better dipole, PBD) can be reused:
     $R(r) = R_{profile}(r;\ \eta_{mix})$.
   - ``"independent"``: polarisation-preserving scattering; each mode diffuses
     on its own with the share $w_b = T_b/(T_o+T_e)$ of the entering power
     (normal incidence, exact o/e split) and its own boundary:
     $R(r) = \sum_b w_b\,R_{profile}(r;\ \eta_b)$.

Both are continuous in Δn and reduce to the isotropic profile with
η = n_o/n_outside at Δn = 0 (n̄_e = n_o exactly). The BSSRDF uses the
unpolarised o+e transmittance of the exact boundary solve on both sides,
$S_d = \frac1\pi\,[1-R(\omega_i)]\,R(|x_i-x_o|)\,[1-R(\omega_o)]$, which at
Δn = 0 is Jensen's $F_t R F_t$.
"""

import jax.numpy as jnp
import numpy as np

from .._numerics import norm
from ..optics import fresnel_split
from .boundary import (
    boundary_modes,
    effective_extraordinary_index,
    mode_etas,
    modes_profile,
    modes_total,
)
from .profiles import profile_jit

__all__ = [
    "effective_extraordinary_index",
    "mode_etas",
    "birefringent_profile",
    "birefringent_total",
    "bssrdf_birefringent",
]


@profile_jit(static_argnames=("mixing", "profile_name"))
def birefringent_profile(r, sigma_a, sigma_s_prime, n_o, delta_n, optic_axis, normal, n_outside=1.0, *, mixing="depolarized", profile_name="dipole", g=0.0, **knobs):
    r"""Diffuse reflectance profile R(r) (mm⁻²) of a uniaxial medium (module docstring).

    $R(r) = \sum_k w_k R_{profile}(r; \eta_k)$ over
    :func:`birefjax.scatter.boundary_modes` (normal-incidence entry split for
    ``"independent"``). **Arguments:** ``r`` mm; ``sigma_a``,
    ``sigma_s_prime`` mm⁻¹; ``n_o``, ``delta_n`` (Δn = n_e − n_o);
    ``optic_axis`` (3,); ``normal`` (3,) surface normal (either sign);
    ``n_outside``; ``g`` the HG mean cosine passed to the profile. Static:
    ``mixing`` (``"depolarized"`` | ``"independent"``), ``profile_name``
    (registry) and its ``knobs``. Δn = 0 gives
    ``profile(profile_name)(r, σa, σs′, n_o/n_outside)``.
    """
    modes = boundary_modes(n_o, delta_n, optic_axis, normal, n_outside, mixing=mixing)
    return modes_profile(profile_name, r, sigma_a, sigma_s_prime, modes, g=g, **knobs)


@profile_jit(static_argnames=("mixing", "profile_name"))
def birefringent_total(sigma_a, sigma_s_prime, n_o, delta_n, optic_axis, normal, n_outside=1.0, *, mixing="depolarized", profile_name="dipole", g=0.0, **knobs):
    r"""Total diffuse reflectance $\int 2\pi r R(r) dr$ of :func:`birefringent_profile`."""
    modes = boundary_modes(n_o, delta_n, optic_axis, normal, n_outside, mixing=mixing)
    return modes_total(profile_name, sigma_a, sigma_s_prime, modes, g=g, **knobs)


@profile_jit(static_argnames=("mixing", "profile_name", "fresnel_method"))
def bssrdf_birefringent(x_i, w_i, normal_i, x_o, w_o, normal_o, sigma_a, sigma_s_prime, n_o, delta_n, optic_axis, n_outside=1.0, *, mixing="depolarized", profile_name="dipole", fresnel_method="exact", g=0.0, **knobs):
    r"""Birefringent diffusion BSSRDF, mm⁻² sr⁻¹:

    $S_d = \frac1\pi[1-R(\omega_i)]\;\tfrac12\big(R(|x_i-x_o|; \mathbf n_i) + R(|x_i-x_o|; \mathbf n_o)\big)\;[1-R(\omega_o)]$.

    $1 - R(\omega) = T_o + T_e$ from :func:`birefjax.optics.fresnel_split`
    (``fresnel_method`` ``"exact"`` or ``"projected"``) at each point's normal;
    ``w_i``, ``w_o`` point away from the surface, normals outward. The radial
    profile :func:`birefringent_profile` depends on the normal through the
    boundary modes; it is averaged over the two points' normals, which makes
    $S_d$ exactly reciprocal, $S_d(x_i,\omega_i; x_o,\omega_o) = S_d(x_o,\omega_o; x_i,\omega_i)$,
    also when the normals differ (tested). With equal normals it is
    $\frac1\pi[1-R(\omega_i)]\,R(|x_i-x_o|)\,[1-R(\omega_o)]$.
    """
    r = norm(jnp.asarray(x_i) - jnp.asarray(x_o))
    prof = lambda n: birefringent_profile(r, sigma_a, sigma_s_prime, n_o, delta_n, optic_axis, n, n_outside, mixing=mixing, profile_name=profile_name, g=g, **knobs)
    R = 0.5 * (prof(normal_i) + prof(normal_o))

    def trans(w, n):
        s = fresnel_split(-jnp.asarray(w), -jnp.asarray(n), optic_axis, n_outside, n_o, delta_n=delta_n, method=fresnel_method)
        return s.T_o + s.T_e

    return trans(w_i, normal_i) * R * trans(w_o, normal_o) / np.pi
