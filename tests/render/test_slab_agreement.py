"""The beam-spot slices and the mesh renderer describe the same flat medium alike.

Physical quantity: the multiple-scattering exitance M at the centre of a flat
surface under a uniform directional light of unit irradiance at polar angle θ.
For the mesh renderer (a large flat box, `geometry.slab_mesh`; its shadowed
irradiance stage, per-sample entry split and boundary modes, and the gather)
it is L_ms π / T_view at a query point on the top face. For the slices it is
the plane integral of the pencil-beam map `beam_spot_maps(...)["multiple"]`
times cos θ (superposition of pencil beams: a uniform light is a pencil beam
at every point, and the slices' map is the response to one). Both use the
package's one boundary model, so they must agree up to the quadrature of the
sample set and of the map and the box's finite size (the profile tail beyond
its edge is e^{-σtr·20 mm} ≈ 1e-4 of the total here). The independent third
value is the closed-form plane integral of the profile
(`scatter.birefringent_total`, d'Eon 2012 better-dipole / Jensen 2001 dipole
totals) times the entry transmittance (`optics.fresnel_split`).
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax import optics, scatter
from birefjax.geometry import DirectionalLight, build_bvh, centroid_samples, slab_mesh
from birefjax.medium import Medium
from birefjax.render import PinholeCamera, RenderSettings, Scene, beam_spot_maps
from birefjax.render.stages import irradiance_stage, multiple_scattering

N_O, DN = 1.658, -0.172  # calcite at 589 nm (Ghosh 1999)


# (σa, σs′ mm⁻¹, box width mm, cells per side): cheap default (σtr ≈ 1 mm⁻¹, tail e^{−10} at the
# edge, spacing 0.45 mm vs 1/σt′ = 0.9 mm) and a larger, slower box of a weaker absorber.
# The cheap case takes the exact irradiance of the convex box, max(n·ω, 0) (no face shadows
# another); the slow one runs the renderer's shadow-ray irradiance stage.
CASES = [
    (0.3, 0.8, 20.0, 16, False),
    pytest.param(0.1, 0.8, 30.0, 30, True, marks=pytest.mark.slow),
]


@pytest.mark.parametrize("sigma_a, sigma_sp, width, cells, shadow_rays", CASES)
def test_slices_and_mesh_renderer_agree_on_a_flat_box(sigma_a, sigma_sp, width, cells, shadow_rays):
    th = math.radians(30.0)
    axis = (math.sin(0.6), 0.0, math.cos(0.6))
    med = Medium(jnp.asarray([sigma_a]), jnp.asarray([sigma_sp]), 0.0, N_O, DN, axis)
    settings = RenderSettings(fresnel="exact", profile="dipole")
    # mesh: width² top face of square cells, 4 samples per triangle
    mesh = slab_mesh(width=width, depth=width, thickness=4.0, n_xy=cells)
    samples = centroid_samples(mesh, 4 * mesh.n_faces)
    light = DirectionalLight(jnp.asarray([math.sin(th), 0.0, math.cos(th)]), jnp.asarray([1.0]))
    cam = PinholeCamera((0.0, 0.0, 50.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), fov=0.3, width=2, height=2)
    scene = Scene(med, cam, build_bvh(mesh), samples, light, jnp.asarray(0.01), jnp.asarray([0.0]))
    if shadow_rays:
        E_lit = irradiance_stage(scene)
    else:
        E_lit = jnp.maximum(samples.normals @ light.to_light, 0)[:, None]
    x = jnp.asarray([[0.0, 0.0, 0.0], [1.3, -0.7, 0.0]])
    L = eqx.filter_jit(multiple_scattering)(scene, settings, x, jnp.ones((2, 1)), E_lit)
    M_mesh = np.asarray(L)[:, 0] * np.pi

    # slices: the pencil-beam map along the light's propagation direction, integrated over the plane
    h = width / 2
    n = int(round(width / 0.1)) + 1
    xs = jnp.linspace(-h, h, n)
    d = jnp.asarray([-math.sin(th), 0.0, -math.cos(th)])
    m = jax.jit(lambda md: beam_spot_maps(d, md, xs, xs, settings.replace(single_o=False))["multiple"])(med)
    dx = float(xs[1] - xs[0])
    M_slices = float(np.sum(np.asarray(m))) * dx * dx * math.cos(th)

    # closed form: entry transmittance × plane integral of the profile (depolarised boundary at normal +z)
    sp = optics.fresnel_split(d, jnp.asarray([0.0, 0.0, -1.0]), jnp.asarray(axis), 1.0, N_O, delta_n=DN)
    tot = scatter.birefringent_total(sigma_a, sigma_sp, N_O, DN, jnp.asarray(axis), jnp.asarray([0.0, 0.0, 1.0]), profile_name="dipole")
    M_ref = float(sp.T_o + sp.T_e) * float(tot) * math.cos(th)

    # measured: 7e-5 (30 mm box); tolerance 1e-3
    assert M_slices == pytest.approx(M_ref, rel=1e-3)
    np.testing.assert_allclose(M_mesh, M_ref, rtol=1e-3)
    np.testing.assert_allclose(M_mesh, M_slices, rtol=1e-3)
    # the agreement resolves the boundary model: the isotropic η_o value fails the tolerance (1.3e-3 off)
    iso = float(sp.T_o + sp.T_e) * float(scatter.profile_total("dipole", sigma_a, sigma_sp, N_O)) * math.cos(th)
    err = float(np.max(np.abs(M_mesh / M_slices - 1)))
    assert abs(iso / M_ref - 1) > max(2 * err, 1e-3)
    assert jax.numpy.all(jnp.isfinite(L))
