"""The mesh Monte Carlo's exitance in the renderer's units (issue 15,
``birefjax.render.truth``).

References, each independent of the code under test:

- the hemispherical (diffuse) Fresnel reflectance of a dielectric seen from
  outside, r̄ = 2∫₀¹ R_F(μ) μ dμ, by scipy's adaptive quadrature of the
  textbook unpolarised Fresnel formulas written out here (Born & Wolf §1.5);
  r̄(n = 1.5) = 0.0918 (e.g. Judd, J. Res. NBS 29, 329 (1942), Table 1:
  0.092);
- the camera view of a box by the closed-form ray–box (slab) intersection
  (Kay & Kajiya, SIGGRAPH 1986), with the exitance prescribed per box side.
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

from birefjax.geometry import box_mesh, build_bvh
from birefjax.medium import Medium
from birefjax.render import (
    PinholeCamera,
    camera_rays,
    exit_law_norm,
    face_groups,
    group_exitance,
    truth_view,
)


def fresnel_unpolarised(mu_out, n):
    """Unpolarised reflectance of light from outside (index 1) at cos θ = mu_out onto index n."""
    mu_out = np.clip(mu_out, 0.0, 1.0)
    st = np.sqrt(1 - mu_out**2) / n
    mt = np.sqrt(1 - st**2)
    rs = (mu_out - n * mt) / (mu_out + n * mt)
    rp = (n * mu_out - mt) / (n * mu_out + mt)
    return 0.5 * (rs**2 + rp**2)


def diffuse_reflectance(n):
    return 2 * quad(lambda m: fresnel_unpolarised(m, n) * m, 0, 1, epsabs=1e-12)[0]


def _medium(n_o, dn=0.0):
    return Medium(sigma_a=0.01, sigma_s=1.0, g=0.0, n_o=n_o, delta_n=dn, optic_axis=(0.3, 0.2, 0.9), n_outside=1.0)


def test_exit_law_norm_is_one_minus_diffuse_fresnel():
    """c(n) = 1 − r̄: at n = 1.5 r̄ = 0.0918 (Judd 1942: 0.092), and at 1.61 and 1.3
    against scipy's quadrature of the Fresnel formulas; a tilted normal gives the same."""
    assert abs(diffuse_reflectance(1.5) - 0.0918) < 5e-4
    normals = jnp.asarray([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]])
    for n in (1.3, 1.5, 1.61):
        c = np.asarray(exit_law_norm(_medium(n), normals, birefringent=False))
        np.testing.assert_allclose(c, 1 - diffuse_reflectance(n), rtol=2e-4)


def test_exit_law_norm_birefringent_at_zero_delta_n():
    """The exact o/e split path at Δn = 0 integrates to the isotropic 1 − r̄ (scipy)."""
    c = np.asarray(exit_law_norm(_medium(1.61, 0.0), jnp.asarray([[0.0, 0.0, 1.0]]), birefringent=True))
    np.testing.assert_allclose(c, 1 - diffuse_reflectance(1.61), rtol=5e-4)


def _box_hits(o, d, lo, hi):
    """Closed-form slab test: (hit, t, axis, side) of rays (P, 3) against the box [lo, hi]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    tn = np.minimum(t1, t2)
    tf = np.maximum(t1, t2)
    t_in = tn.max(axis=1)
    axis = tn.argmax(axis=1)
    hit = (t_in <= tf.min(axis=1)) & (t_in > 0)
    side = np.where(d[np.arange(len(d)), axis] < 0, 1, 0)  # entering through the max side when moving down
    return hit, t_in, axis, side


def test_truth_view_of_a_box_matches_closed_form():
    """Each pixel of the truth view of a box with prescribed exitance per side is
    E_side · (1 − R_F(cos θ)) / (π (1 − r̄)): θ from the closed-form ray–box hit,
    R_F and r̄ from the formulas above; the stderr channel scales the same way."""
    mesh = box_mesh((4.0, 3.0, 2.0))
    n_idx = 1.5
    fn = mesh.face_normals()
    side_id = {(ax, s): 2 * ax + s for ax in range(3) for s in (0, 1)}
    face_side = np.array([side_id[(int(np.argmax(np.abs(v))), int(v[np.argmax(np.abs(v))] > 0))] for v in fn])
    E_side = np.array([0.3, 0.5, 0.7, 0.9, 1.1, 1.3])
    E = E_side[face_side]
    cam = PinholeCamera((2.5, -7.0, 6.0), (0.0, 0.0, 0.0), fov=math.radians(40.0), width=40, height=32)
    view = truth_view(build_bvh(mesh), cam, _medium(n_idx), E, 0.1 * E, face_normals=fn, birefringent=False)
    o, d = (np.asarray(a, np.float64) for a in camera_rays(cam))
    lo, hi = mesh.bounds
    hit, t, axis, side = _box_hits(o, d, lo, hi)
    mask = view.mask.reshape(-1)
    assert hit.sum() > 300 and np.mean(mask == hit) > 0.99  # silhouette pixels may differ by rounding
    ok = hit & mask
    nrm = np.zeros((hit.size, 3))
    nrm[np.arange(hit.size), axis] = np.where(side == 1, 1.0, -1.0)
    cos = -np.sum(d * nrm, axis=1)
    expect = E_side[2 * axis + side] * (1 - fresnel_unpolarised(cos, n_idx)) / (np.pi * (1 - diffuse_reflectance(n_idx)))
    got = view.radiance.reshape(-1)
    np.testing.assert_allclose(got[ok], expect[ok], rtol=2e-3)
    np.testing.assert_allclose(view.stderr.reshape(-1)[ok], 0.1 * expect[ok], rtol=2e-3)
    assert np.all(view.radiance.reshape(-1)[~mask] == 0) and np.all(view.face.reshape(-1)[~mask] == -1)


def test_face_groups_and_group_exitance():
    """A box about the z axis: the four sides are 'outward side' faces, top 'up', bottom
    'down'; the group mean is the area-weighted mean and its error the quadrature sum."""
    mesh = box_mesh((2.0, 2.0, 2.0), subdivisions=(2, 2, 2))
    g, ng = face_groups(mesh.triangles().mean(axis=1), mesh.face_normals(), n_height=2, n_angle=4)
    kind = g // 8
    fn = mesh.face_normals()
    assert np.all(kind[fn[:, 2] > 0.9] == 2) and np.all(kind[fn[:, 2] < -0.9] == 3)
    assert np.all(kind[np.abs(fn[:, 2]) < 0.1] == 0)
    vals = np.arange(mesh.n_faces, dtype=float)
    errs = np.ones(mesh.n_faces)
    m, e, A = group_exitance(vals, errs, mesh.face_areas(), g, ng)
    for k in np.unique(g):
        sel = g == k
        a = mesh.face_areas()[sel]
        assert m[k] == pytest.approx(np.sum(a * vals[sel]) / a.sum())
        assert e[k] == pytest.approx(np.sqrt(np.sum(a**2)) / a.sum())
    assert np.isnan(m[np.setdiff1d(np.arange(ng), g)]).all()


def test_compare_groups_across_tessellations_and_multiple_part():
    """Group comparison between two tessellations, against hand arithmetic: truth faces
    (areas 1, 3 in group 0; 2 in group 1) vs model faces (area 4 in group 0; 1 in group 1);
    a group above the noise cut is left out. The multiple part subtracts the single part and
    its variance."""
    from birefjax.render import compare_groups, multiple_part

    t, te, ta, tg = np.array([2.0, 4.0, 1.0]), np.array([0.1, 0.1, 0.5]), np.array([1.0, 3.0, 2.0]), np.array([0, 0, 1])
    m, ma, mg = np.array([3.0, 2.0]), np.array([4.0, 1.0]), np.array([0, 1])
    table, s = compare_groups(t, te, ta, tg, m, ma, mg, 3, max_noise=0.2)
    assert table["truth"][0] == pytest.approx((2 + 12) / 4) and table["truth_err"][0] == pytest.approx(np.sqrt(0.01 + 0.09) / 4)
    assert table["rel"][0] == pytest.approx(3 / 3.5 - 1) and table["rel"][1] == pytest.approx(1.0)
    assert list(table["ok"]) == [True, False, False]  # group 1: noise 0.5 > 0.2; group 2 empty
    assert s["groups_measured"] == 1 and s["ratio"] == pytest.approx(3 / 3.5)
    assert s["median_abs_z"] == pytest.approx(0.5 / (np.sqrt(0.1) / 4))
    fm, fe = multiple_part(np.array([1.0, 0.5]), np.array([0.5, 0.1]), np.array([0.25, 0.1]), np.array([0.3, 0.2]))
    np.testing.assert_allclose(fm, [0.75, 0.4])
    np.testing.assert_allclose(fe, [0.4, 0.0])
