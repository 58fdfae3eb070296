"""The cup image pass: static term selection, no recompilation, Δn = 0 ≡ isotropic,
tessellation independence.

References: the isotropic renderer (single_e not traced, isotropic Fresnel)
as the independent path for Δn = 0 — at Δn = 0 the e-ray coincides with the
o-ray, T_o + T_e = 1 − R and n_e = n_o, so the birefringent path must give
the isotropic image; and a finer tessellation of the same cup as the
reference for the image energy.
"""

import dataclasses as dc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.render import RenderSettings, render_image
from birefjax.render.stages import shade_surface
from tests.render.conftest import make_scene

SETTINGS = RenderSettings(samples_per_ray=4, fresnel="projected")


def test_e_ray_work_not_traced_when_off(small_scene, surface_inputs, e_ray_calls):
    """single_e=False traces no refract_extraordinary / fresnel_split call, and its jaxpr is smaller."""
    scene, _ = small_scene
    x, n, d, lit = surface_inputs[1]
    calls = e_ray_calls
    sizes = {}
    for bire in (True, False):
        for k in calls:
            calls[k] = 0
        st = SETTINGS.replace(single_e=bire)
        jaxpr = jax.make_jaxpr(lambda s, st=st: shade_surface(s, st, x, n, d, lit))(scene)
        sizes[bire] = len(str(jaxpr))
        if bire:
            assert calls["fresnel_split"] > 0  # the view split (scatter's own jit may be cached)
        else:
            assert calls == {"refract_extraordinary": 0, "fresnel_split": 0}
    assert sizes[False] < 0.6 * sizes[True], sizes


def test_new_material_values_do_not_retrace(small_scene, surface_inputs):
    """A jitted shading pass traces once for two media with different values (and the output changes)."""
    scene, _ = small_scene
    x, n, d, lit = surface_inputs[1]
    traces = []

    @eqx.filter_jit
    def f(sc):
        traces.append(1)
        return shade_surface(sc, SETTINGS, x, n, d, lit).single_o

    a = f(scene)
    med2 = dc.replace(scene.medium, sigma_s=scene.medium.sigma_s * 0.5, n_o=scene.medium.n_o + 0.1)
    b = f(dc.replace(scene, medium=med2))
    assert len(traces) == 1
    assert not np.allclose(np.asarray(a), np.asarray(b))


@pytest.mark.single_pass
def test_delta_n_zero_equals_isotropic_renderer(small_scene, surface_inputs):
    """Δn = 0 through the birefringent path (e-ray traced) == the isotropic path (not traced)."""
    scene, _ = small_scene
    vis = surface_inputs[0]
    iso_scene = dc.replace(scene, medium=dc.replace(scene.medium, delta_n=jnp.zeros_like(scene.medium.delta_n)))
    st = SETTINGS  # projected split: exact optics at Δn = 0 is tested in tests/optics
    a = render_image(iso_scene, st, visibility=vis, block=256)
    b = render_image(iso_scene, st.for_medium(0.0), visibility=a["visibility"], irradiance=a["irradiance"], block=256)
    assert st.single_e and not st.for_medium(0.0).single_e
    for term in ("specular", "multiple"):
        np.testing.assert_allclose(a[term], b[term], rtol=2e-4, atol=1e-7, err_msg=term)
    np.testing.assert_allclose(a["single_o"] + a["single_e"], b["single_o"], rtol=2e-4, atol=1e-7)
    np.testing.assert_allclose(a["total"], b["total"], rtol=2e-4, atol=1e-7)
    assert float(a["total"][a["mask"] > 0].mean()) > 0


@pytest.mark.slow  # 21-29 s of compiles (two meshes); `pytest -m slow`
def test_image_energy_independent_of_tessellation():
    """Mean radiance of the cup image at 24×3 vs 72×9 facets agrees within 3 %
    (stated tolerance; the silhouette and the faceted normals differ;
    measured 0.23 %)."""
    res = {}
    for segs, rings in ((24, 3), (72, 9)):
        scene, mesh = make_scene(segments=segs, rings=rings, size=24, n_samples=4 * 2 * segs * (rings + 8))
        out = render_image(scene, SETTINGS, block=256, fast_compile=True)
        res[segs] = float(out["total"].mean()), float(out["multiple"].mean()), float(out["mask"].mean())
    coarse, fine = res[24], res[72]
    rel = abs(coarse[0] - fine[0]) / fine[0]
    print(f"tessellation: total mean {coarse[0]:.5f} vs {fine[0]:.5f} (rel {rel:.3%}); multiple {coarse[1]:.5f} vs {fine[1]:.5f}; coverage {coarse[2]:.3f} vs {fine[2]:.3f}")
    assert rel < 0.03
