r"""The exit law of the multiple-scattering term: the profile's exitance as radiance.

A diffusion profile R_d(r) (Jensen, Marschner, Levoy & Hanrahan, SIGGRAPH
2001) or a Monte Carlo table R(r) is the *exitance* that has already crossed
the boundary. The renderer spreads it over directions with the view ray's
Fresnel transmittance T(ω; n) = 1 − R(ω; n) (:func:`birefjax.render.single.view_split`),

$$L_{ms}(x, \omega) = \frac{T(\omega; n)}{\pi\,c(n)}\,M(x),\qquad
c(n) = \frac1\pi\int_{2\pi} T(\omega; n)\cos\theta\,d\omega = 1 - \bar r(n),$$

normalised so that ∫ L_ms cos θ dω = M: the rendered exitance is the
profile's (pbrt-v3's ``SeparableBSSRDF::Sw`` divides by
c = 1 − 2 FM₁(1/η) for the same reason; Pharr, Jakob & Humphreys,
*Physically Based Rendering*, 3rd ed., §11.4.2). Without it every render is
c·M: 0.892 at n = 1.61. For an isotropic boundary c depends on the index
only; for the birefringent split at the normal it depends on the normal only
through its angle to the optic axis, (n·ĉ)², and is interpolated from
``N_AXIS_NODES`` exact hemispherical integrals.
"""

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["exit_law_at", "exit_law_from_reflectance", "exit_law_nodes", "exit_law_norm", "hemisphere_quadrature",
           "outgoing_directions", "tangent_frame"]

N_AXIS_NODES = 9  # (n·ĉ)² nodes of the birefringent c(n), uniform on [0, 1]


def hemisphere_quadrature(n_mu: int, n_phi: int, dtype):
    """Quadrature of ∫_{2π} f cos θ dω: nodes (μ, φ) and weights w with
    Σ w = π (Gauss–Legendre in μ on [0, 1], midpoints in φ)."""
    x, wx = np.polynomial.legendre.leggauss(int(n_mu))
    mu, wmu = 0.5 * (x + 1), 0.5 * wx
    phi = (np.arange(int(n_phi)) + 0.5) * (2 * np.pi / int(n_phi))
    M, P = np.meshgrid(mu, phi, indexing="ij")
    W = (wmu * mu)[:, None] * np.full(phi.shape, 2 * np.pi / int(n_phi))[None, :]
    return tuple(jnp.asarray(a.reshape(-1), dtype) for a in (M, P, W))


def tangent_frame(n):
    """Two unit tangents (u, v) completing the unit normal ``n`` (3,)."""
    a = jnp.where(jnp.abs(n[0]) < 0.9, jnp.array([1.0, 0.0, 0.0], n.dtype), jnp.array([0.0, 1.0, 0.0], n.dtype))
    u = jnp.cross(n, a)
    u = u / jnp.linalg.norm(u)
    return u, jnp.cross(n, u)


def outgoing_directions(n, mu, phi):
    """Unit outgoing directions (K, 3) about the normal ``n`` (3,)."""
    u, v = tangent_frame(n)
    st = jnp.sqrt(jnp.maximum(1 - mu * mu, 0))
    return mu[:, None] * n + (st * jnp.cos(phi))[:, None] * u + (st * jnp.sin(phi))[:, None] * v


def _norms(medium, normals, *, birefringent, fresnel, n_mu, n_phi):
    """c per normal ``(F, 3)`` → ``(F,) + R.shape`` (per band for a dispersive medium)."""
    from .single import view_split

    normals = jnp.asarray(normals)
    mu, phi, w = hemisphere_quadrature(n_mu, n_phi, normals.dtype)

    def one(n):
        d = -outgoing_directions(n, mu, phi)
        R = jax.vmap(lambda di: view_split(medium, di, n, birefringent=birefringent, fresnel=fresnel).R)(d)
        return jnp.tensordot(w, 1 - R, axes=(0, 0)) / jnp.pi

    return jax.lax.map(one, normals, batch_size=256)


def exit_law_norm(medium, normals, *, birefringent: bool, fresnel: str = "exact", n_mu: int = 16, n_phi: int = 16):
    r"""$c(n) = \frac1\pi\int_{2\pi}(1 - R(\omega; n))\cos\theta\,d\omega$ per
    normal ``(F, 3)`` → ``(F,)`` (the first band of a dispersive medium):
    the hemispherical integral of the renderer's exit law
    (:func:`birefjax.render.single.view_split`; the o/e split at the optic
    axis when ``birefringent``). Isotropic: $1 - \bar r$,
    $\bar r = 2\int_0^1 R_F(\mu)\mu\,d\mu$ (the diffuse Fresnel reflectance
    from outside; ≈ 0.092 at n = 1.5)."""
    c = _norms(medium, normals, birefringent=birefringent, fresnel=fresnel, n_mu=n_mu, n_phi=n_phi)
    return jnp.reshape(c, (c.shape[0], -1))[:, 0]


def exit_law_nodes(medium, dtype, *, n_mu: int = 16, n_phi: int = 16):
    """The boundary solves behind the birefringent :func:`exit_law_at`:
    ``(d, normals)`` ``(N_AXIS_NODES · n_mu · n_phi, 3)`` each, the view
    directions (into the surface) and outward normals of the hemispherical
    integrals at the ``N_AXIS_NODES`` angles to the optic axis, so that a
    caller can solve them in one vmapped batch with its own
    (:func:`birefjax.render.shade_surface`) and hand the reflectances to
    :func:`exit_law_from_reflectance`."""
    axis = jnp.asarray(medium.optic_axis, dtype)
    axis = axis / jnp.sqrt(jnp.sum(axis * axis))
    u, _ = tangent_frame(axis)
    t = jnp.linspace(0.0, 1.0, N_AXIS_NODES, dtype=dtype)
    nodes = jnp.sqrt(1 - t)[:, None] * u + jnp.sqrt(t)[:, None] * axis
    mu, phi, _ = hemisphere_quadrature(n_mu, n_phi, dtype)
    d = jax.vmap(lambda n: -outgoing_directions(n, mu, phi))(nodes)  # (nodes, n_mu·n_phi, 3)
    return d.reshape(-1, 3), jnp.repeat(nodes, mu.shape[0], axis=0)


def exit_law_from_reflectance(medium, normals, R, *, n_mu: int = 16, n_phi: int = 16):
    """:func:`exit_law_at` (birefringent, scalar indices) from the
    reflectances ``R`` ``(N_AXIS_NODES · n_mu · n_phi,)`` of the solves
    :func:`exit_law_nodes` lists: the same quadrature and interpolation."""
    normals = jnp.asarray(normals)
    dtype = normals.dtype
    _, _, w = hemisphere_quadrature(n_mu, n_phi, dtype)
    c = jnp.tensordot(1 - R.reshape(N_AXIS_NODES, -1), w, axes=(1, 0)) / jnp.pi  # (N_AXIS_NODES,)
    axis = jnp.asarray(medium.optic_axis, dtype)
    axis = axis / jnp.sqrt(jnp.sum(axis * axis))
    t = jnp.linspace(0.0, 1.0, N_AXIS_NODES, dtype=dtype)
    tq = jnp.clip(jnp.sum(normals * axis, axis=-1) ** 2, 0.0, 1.0)
    return jnp.interp(tq, t, c)


def exit_law_at(medium, normals, *, birefringent: bool, fresnel: str = "exact", n_mu: int = 16, n_phi: int = 16):
    r"""c(n) at many shading normals ``(K, 3)`` → ``(K,) + R.shape`` (``R`` of
    :func:`birefjax.render.single.view_split`: per band for a dispersive
    medium), cheaply: isotropic, one hemispherical integral for all; with the
    birefringent split, the exact integral at ``N_AXIS_NODES`` angles to the
    optic axis, uniform in t = (n·ĉ)² ∈ [0, 1], and linear interpolation in t
    (within 2e-5 of :func:`exit_law_norm` at every normal for the seed's
    Δn = 0.03 and calcite's −0.17; tests/render/test_exit_law.py)."""
    normals = jnp.asarray(normals)
    kw = dict(birefringent=birefringent, fresnel=fresnel, n_mu=n_mu, n_phi=n_phi)
    dtype = normals.dtype
    if not birefringent:
        c = _norms(medium, jnp.asarray([[0.0, 0.0, 1.0]], dtype), **kw)[0]
        return jnp.broadcast_to(c, normals.shape[:1] + c.shape)
    axis = jnp.asarray(medium.optic_axis, dtype)
    axis = axis / jnp.sqrt(jnp.sum(axis * axis))
    u, _ = tangent_frame(axis)
    t = jnp.linspace(0.0, 1.0, N_AXIS_NODES, dtype=dtype)
    nodes = jnp.sqrt(1 - t)[:, None] * u + jnp.sqrt(t)[:, None] * axis
    c = _norms(medium, nodes, **kw)  # (N_AXIS_NODES,) + R.shape
    tq = jnp.clip(jnp.sum(normals * axis, axis=-1) ** 2, 0.0, 1.0)
    flat = jnp.reshape(c, (N_AXIS_NODES, -1))
    out = jax.vmap(lambda col: jnp.interp(tq, t, col), in_axes=1, out_axes=1)(flat)
    return jnp.reshape(out, normals.shape[:1] + c.shape[1:])
