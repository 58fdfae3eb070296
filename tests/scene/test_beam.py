"""birefjax.scene beam helpers.

References: Snell's law n_out sin θi = n_o sin θt for the ordinary ray
(Born & Wolf §1.5); with Δn = 0 the e ray is the o ray (no walk-off); the
e-ray walk-off for an optic axis at 45° to the wave normal is
tan ρ = (n_o² − n_e²) sin 2θ / (2 (n_e² cos²θ + n_o² sin²θ)) (Born & Wolf
§15.3, the angle between wave normal and ray).
"""

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.scene import (
    BeamConfig,
    MediumConfig,
    beam_maps,
    build_medium,
    pixel_centres,
    refracted_rays,
    render_settings,
)
from birefjax.scene.sections import RenderConfig


def test_ordinary_ray_obeys_snell_and_dn0_has_no_walkoff():
    m = build_medium(MediumConfig(n_o=1.5, delta_n=0.0, n_outside=1.0))
    r = refracted_rays(m, 50.0)
    ro = np.asarray(r["ray_o"])
    assert ro[2] < 0
    np.testing.assert_allclose(math.hypot(ro[0], ro[1]), math.sin(math.radians(50.0)) / 1.5, rtol=1e-5)
    np.testing.assert_allclose(r["ray_e"], r["ray_o"], atol=1e-6)
    assert abs(r["walkoff_rad"]) < 1e-6


def test_walkoff_at_normal_incidence_matches_born_wolf():
    """Normal incidence, axis at 45° in the x–z plane: the wave normal is −z
    (θ = 45° to the axis), the ray walks off by ρ."""
    n_o, dn = 1.6584, -0.172
    n_e = n_o + dn
    ax = (math.sqrt(0.5), 0.0, math.sqrt(0.5))
    m = build_medium(MediumConfig(n_o=n_o, delta_n=dn, optic_axis=ax))
    r = refracted_rays(m, 0.0)
    th = math.radians(45.0)
    rho = math.atan(abs(n_o**2 - n_e**2) * math.sin(2 * th) / (2 * (n_e**2 * math.cos(th) ** 2 + n_o**2 * math.sin(th) ** 2)))
    np.testing.assert_allclose(abs(r["walkoff_rad"]), rho, rtol=1e-4)
    np.testing.assert_allclose(r["oe_ray_angle_rad"], rho, rtol=1e-4)


def test_pixel_centres():
    np.testing.assert_allclose(np.asarray(pixel_centres(2.0, 4)), [-1.5, -0.5, 0.5, 1.5])


@pytest.mark.slow
def test_beam_maps_new_material_does_not_recompile():
    """Same settings and shapes, new σ and Δn: the cached program runs
    (compile_s = 0) and the maps change with the material."""
    beam = BeamConfig(incidence_deg=30.0, half_width_mm=2.0, pixels=6)
    mc = MediumConfig(optic_axis=(math.sqrt(0.5), 0.0, math.sqrt(0.5)))
    st = render_settings(RenderConfig(samples_per_ray=2, specular=False), mc.delta_n)
    a, c1, _ = beam_maps(build_medium(mc), beam, st)
    med2 = dataclasses.replace(build_medium(mc), sigma_s=jnp.asarray([0.9]), delta_n=jnp.asarray(0.05))
    b, c2, _ = beam_maps(med2, beam, st)
    assert c2 == 0.0 and c1 >= 0.0
    assert a["total"].shape[:2] == (6, 6) and np.all(np.isfinite(a["total"]))
    assert not np.allclose(a["total"], b["total"])
