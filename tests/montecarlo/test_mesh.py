"""Mesh Monte Carlo (``simulate_mesh``) against independent references.

References: the slab Monte Carlo (``simulate_slab``, itself validated
against van de Hulst's tables, MCML and iadpython adding-doubling in
``test_slab.py``) for a cube far larger than the transport length; the
Fresnel equations for the specular part; exact projected areas for the
directional light. Statistical checks are z-tests with both runs' standard
errors (|z| < 3) at a fixed key. The slab runs share ``test_slab.py``'s
static settings (one compile per precision for the module pair). The cube
comparisons run in float32 whatever ``JAX_ENABLE_X64`` says (marker
``precision_pinned``: CI runs them once): their tolerance is the Monte Carlo
noise, far above float32 rounding (tallies are summed in float64 on the
host); the float64 walk is checked by the energy balance here and by
``test_slab.py``.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from birefjax.errors import InputError
from birefjax.geometry import DirectionalLight, Mesh, box_mesh, sphere_mesh
from birefjax.medium import Medium
from birefjax.montecarlo import PencilBeam, simulate_mesh, simulate_slab
from birefjax.optics.frame import to_walk_frame

R_EDGES = np.linspace(0.0, 2.0, 21)  # as test_slab.py
SLAB_STATIC = dict(batch=1024, map_pixels=32)
Z_MAX = 3.0
CUBE = box_mesh((40.0, 40.0, 40.0), center=(0.0, 0.0, 20.0))  # lit face z = 0
BEAM_UP = PencilBeam((0.0, 0.0, -1.0), (0.0, 0.0, 1.0))
ISO = dict(sigma_a=0.1, sigma_s=1.0, g=0.0)  # transport length 0.91 mm ≪ 20 mm
ETA = 1.4


def mesh_run(key, n, mesh=CUBE, medium=None, source=BEAM_UP, **kw):
    medium = medium if medium is not None else Medium(**ISO, n_o=ETA)
    return simulate_mesh(key, mesh, medium, n_photons=n, source=source, r_edges=R_EDGES, batch=1024, **kw)


def zdiff(a, ea, b, eb):
    return (float(a) - float(b)) / math.sqrt(float(ea) ** 2 + float(eb) ** 2)


@pytest.fixture(scope="module")
def cube_and_slab():
    key = jax.random.key(20261219)
    m = mesh_run(key, 10_000, dtype=jnp.float32)
    s = simulate_slab(
        jax.random.fold_in(key, 1), Medium(**ISO, n_o=ETA), n_photons=10_000, thickness=math.inf, r_edges=R_EDGES,
        dtype=jnp.float32, **SLAB_STATIC,
    )
    return m, s


@pytest.mark.precision_pinned
def test_cube_reproduces_slab_totals(cube_and_slab):
    """Large cube under a normal pencil beam = semi-infinite slab: diffuse
    total, its single-scattering part and the absorbed part within noise; the
    specular part is the normal-incidence Fresnel value ((n−1)/(n+1))²
    (here stochastic: entry is decided per photon)."""
    m, s = cube_and_slab
    assert abs(zdiff(m.total_reflectance, m.total_reflectance_stderr, s.total_reflectance, s.total_reflectance_stderr)) < Z_MAX
    assert abs(zdiff(m.single_reflectance, m.single_reflectance_stderr, s.single_reflectance, s.single_reflectance_stderr)) < Z_MAX
    assert abs(zdiff(m.absorbed, m.absorbed_stderr, s.absorbed, s.absorbed_stderr)) < Z_MAX
    r_sp = ((ETA - 1) / (ETA + 1)) ** 2
    assert abs((float(m.specular) - r_sp) / float(m.specular_stderr)) < Z_MAX


@pytest.mark.precision_pinned
def test_cube_reproduces_slab_profile(cube_and_slab):
    """R(r) and its single part over the first 10 annuli (0–1 mm): χ² of the
    bin differences against 10 degrees of freedom (p > 0.001); exitance on
    the lit face is the only exitance near the beam."""
    m, s = cube_and_slab
    for mv, me, sv, se in [
        (m.profile_values, m.profile_errors, s.profile_values, s.profile_errors),
        (m.single_profile_values, m.single_profile_errors, s.single_profile_values, s.single_profile_errors),
    ]:
        zz = (mv[:10] - sv[:10]) / np.sqrt(me[:10] ** 2 + se[:10] ** 2)
        assert stats.chi2.sf(float(np.sum(zz**2)), 10) > 1e-3, zz


@pytest.mark.precision_pinned
def test_face_exitance_integrates_to_total(cube_and_slab):
    """Σ face_exitance × area = total diffuse reflectance (convex mesh: every
    crossing escapes), and the lit face carries almost all of it."""
    m, _ = cube_and_slab
    per_face = m.face_exitance * m.face_areas
    np.testing.assert_allclose(per_face.sum(), float(m.total_reflectance), rtol=1e-5)  # float32 chunk sums
    lit = np.abs(CUBE.face_normals()[:, 2] + 1) < 1e-12
    assert per_face[lit].sum() > 0.99 * per_face.sum()
    assert np.all(m.face_exitance_errors >= 0)


@pytest.mark.slow  # 17 s in CI: the same walk by two geometry paths
@pytest.mark.precision_pinned
def test_bvh_path_matches_plane_path(cube_and_slab):
    """The general walk (safe ball from the BVH nearest-surface query, ray
    casts; ``max_planes=0``) on the same cube agrees with the convex
    plane-set walk and the slab: totals within noise, nothing leaked."""
    m, s = cube_and_slab
    b = mesh_run(jax.random.key(9), 4_000, max_planes=0, dtype=jnp.float32)
    assert abs(zdiff(b.total_reflectance, b.total_reflectance_stderr, s.total_reflectance, s.total_reflectance_stderr)) < Z_MAX
    assert abs(zdiff(b.total_reflectance, b.total_reflectance_stderr, m.total_reflectance, m.total_reflectance_stderr)) < Z_MAX
    assert abs(zdiff(b.absorbed, b.absorbed_stderr, s.absorbed, s.absorbed_stderr)) < Z_MAX
    assert float(b.leaked) == 0.0 and float(b.lost) == 0.0


def test_energy_balance_per_batch(key):
    """One batch (1024 photons): specular + R + A + lost + leaked − roulette_net
    = 1 to the walk's rounding (every weight change is booked); nothing lost
    or leaked."""
    r = mesh_run(key, 1024, medium=Medium(0.05, 2.0, 0.8, n_o=ETA))
    tol = 1e-5 if jnp.zeros(()).dtype == jnp.float32 else 1e-10
    assert abs(float(r.energy_balance) - 1.0) < tol
    assert float(r.lost) == 0.0 and float(r.leaked) == 0.0
    assert float(r.absorbed) > 0


def test_same_key_same_result(key):
    """Same key → bit-identical tallies (two concurrent streams); another key
    → another sample."""
    a = mesh_run(key, 2_100)
    b = mesh_run(key, 2_100)
    c = mesh_run(jax.random.key(5), 2_100)
    np.testing.assert_array_equal(a.profile_values, b.profile_values)
    np.testing.assert_array_equal(a.face_exitance, b.face_exitance)
    assert float(a.total_reflectance) == float(b.total_reflectance)
    assert float(a.total_reflectance) != float(c.total_reflectance)


# ------------------------------------------------------------------ bad input
def _open_box():
    m = box_mesh((1.0, 1.0, 1.0))
    return Mesh(m.vertices, m.faces[1:])


def _inward_box():
    m = box_mesh((1.0, 1.0, 1.0))
    return Mesh(m.vertices, m.faces[:, ::-1])


@pytest.mark.parametrize(
    "mesh,source,words",
    [
        (_open_box(), PencilBeam((0, 0, -2.0), (0, 0, 1.0)), "open boundary"),
        (_inward_box(), PencilBeam((0, 0, -2.0), (0, 0, 1.0)), "inward"),
        (box_mesh((1.0, 1.0, 1.0)), PencilBeam((5.0, 0, -2.0), (0, 0, 1.0)), "misses"),
        (box_mesh((1.0, 1.0, 1.0)), PencilBeam((0, 0, 0.0), (0, 0, 1.0)), "inside"),
        (box_mesh((1.0, 1.0, 1.0)), "sun", "source"),
    ],
)
def test_bad_input_one_line(key, mesh, source, words):
    with pytest.raises(InputError) as err:
        simulate_mesh(key, mesh, Medium(**ISO, n_o=ETA), n_photons=10, source=source)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_rgb_medium_rejected(key):
    with pytest.raises(InputError, match="one channel"):
        simulate_mesh(key, CUBE, Medium([0.1, 0.2, 0.3], 1.0, n_o=ETA), n_photons=10, source=BEAM_UP)


# ------------------------------------------------------------------ curvature, birefringence, light
@pytest.mark.slow
def test_nonabsorbing_sphere_returns_all_power(key):
    """σa = 0, sphere of radius 2 mm (icosphere, 320 faces), beam along the
    normal of one face through its centroid: every photon leaves (specular +
    diffuse = 1 to rounding, nothing lost or leaked, no roulette since no
    weight is lost), and the specular part is the normal-incidence Fresnel
    reflectance."""
    sph = sphere_mesh(2.0, subdivisions=2)
    c = sph.triangles()[0].mean(axis=0)
    nrm = sph.face_normals()[0]
    beam = PencilBeam(c + 3.0 * nrm, -nrm)
    r = simulate_mesh(key, sph, Medium(0.0, 2.0, 0.5, n_o=ETA), n_photons=4_000, source=beam, r_edges=R_EDGES, batch=1024)
    tol = 1e-5 if jnp.zeros(()).dtype == jnp.float32 else 1e-10
    assert abs(float(r.specular + r.total_reflectance) - 1.0) < tol
    assert float(r.absorbed) == 0.0 and float(r.lost) == 0.0 and float(r.leaked) == 0.0
    r_sp = ((ETA - 1) / (ETA + 1)) ** 2
    assert abs((float(r.specular) - r_sp) / float(r.specular_stderr)) < Z_MAX
    # exitance leaves over the whole sphere, also the far side
    assert np.count_nonzero(r.face_exitance) > 0.9 * sph.n_faces


@pytest.mark.slow
def test_birefringent_cube_reproduces_birefringent_slab():
    """Calcite-like uniaxial cube (n_o = 1.658, n_e = 1.486, tilted axis)
    against the birefringent slab walk (exact o/e split at entry, exact exit
    solve, o/e re-emission): totals within noise."""
    key = jax.random.key(3)
    axis = (0.3, 0.2, 0.9)
    med = Medium(**ISO, n_o=1.658, delta_n=1.486 - 1.658, optic_axis=axis)
    m = mesh_run(key, 6_000, medium=med)
    # the cube is lit from below (world z into the medium): the slab's Medium
    # takes the renderer's frame, the same crystal mirrored in z
    s = simulate_slab(
        jax.random.fold_in(key, 1), Medium(**ISO, n_o=1.658, delta_n=1.486 - 1.658, optic_axis=to_walk_frame(axis)),
        n_photons=6_000, thickness=math.inf, r_edges=R_EDGES, **SLAB_STATIC,
    )
    assert abs(zdiff(m.total_reflectance, m.total_reflectance_stderr, s.total_reflectance, s.total_reflectance_stderr)) < Z_MAX
    assert abs(zdiff(m.single_reflectance, m.single_reflectance_stderr, s.single_reflectance, s.single_reflectance_stderr)) < Z_MAX
    assert abs((float(m.specular) - float(s.specular)) / float(m.specular_stderr)) < Z_MAX


@pytest.mark.slow
def test_directional_light_projected_area_and_shadowing(key):
    """Two unit cubes on the z axis, light from +z: the upper cube shadows
    the lower one, so the incident power per unit irradiance is one face,
    1 mm² (not 2); the specular part is R_F(0)·1 mm²; the shadowed cube's top
    face gets light only from the upper cube's bottom face (re-entry)."""
    a = box_mesh((1.0, 1.0, 1.0), center=(0.0, 0.0, 2.0))
    b = box_mesh((1.0, 1.0, 1.0), center=(0.0, 0.0, 0.0))
    two = Mesh(np.concatenate([a.vertices, b.vertices]), np.concatenate([a.faces, b.faces + a.n_vertices]))
    light = DirectionalLight((0.0, 0.0, 1.0), 1.0)
    r = simulate_mesh(key, two, Medium(0.5, 2.0, 0.0, n_o=ETA), n_photons=20_000, source=light, r_edges=R_EDGES, batch=1024)
    assert r.normalisation == "per unit irradiance"
    assert abs((float(r.incident) - 1.0) / float(r.incident_stderr)) < Z_MAX
    r_sp = ((ETA - 1) / (ETA + 1)) ** 2
    assert abs((float(r.specular) - r_sp) / float(r.specular_stderr)) < Z_MAX
    tol = 1e-5 if jnp.zeros(()).dtype == jnp.float32 else 1e-10
    assert abs(float(r.energy_balance) - 1.0) < tol
    lower = r.face_exitance[a.n_faces:] * r.face_areas[a.n_faces:]
    assert lower.sum() > 0  # light reached the shadowed cube by re-entry only


@pytest.mark.slow
def test_directional_light_on_cube_diagonal(key):
    """Unit cube lit along its body diagonal: the projected area of a convex
    body is ½ Σ_f |n_f·ω| A_f = √3 mm² (Cauchy), sampled uniformly over a disk
    that covers it."""
    light = DirectionalLight((1.0, 1.0, 1.0), 1.0)
    r = simulate_mesh(key, box_mesh((1.0, 1.0, 1.0)), Medium(0.5, 2.0, 0.0, n_o=ETA), n_photons=8_000, source=light,
                      r_edges=R_EDGES, batch=1024)
    assert abs((float(r.incident) - math.sqrt(3)) / float(r.incident_stderr)) < Z_MAX
    tol = 1e-5 if jnp.zeros(()).dtype == jnp.float32 else 1e-10
    assert abs(float(r.energy_balance) - 1.0) < tol


@pytest.mark.slow
@pytest.mark.parametrize("n_transport", [1.0, 3.0, 10.0])
def test_thin_plate_against_slab_and_adding_doubling(key, n_transport):
    """A 40 mm wide plate of 1, 3 and 10 transport lengths (l* = 1/(σa + σs(1−g))):
    diffuse exitance of the lit face and of the far face (transmission,
    unscattered beam included) against the slab Monte Carlo of the same
    thickness and against iadpython adding-doubling (Prahl; 16 quadrature
    points) totals. The face sums' stderr adds the faces' errors in
    quadrature (conservative: exits through two faces are exclusive)."""
    import iadpython

    l_star = 1.0 / (ISO["sigma_a"] + ISO["sigma_s"] * (1 - ISO["g"]))
    t = n_transport * l_star
    plate = box_mesh((40.0, 40.0, t), center=(0.0, 0.0, t / 2))
    m = mesh_run(key, 10_000, mesh=plate)
    s = simulate_slab(jax.random.fold_in(key, 1), Medium(**ISO, n_o=ETA), n_photons=10_000, thickness=t, r_edges=R_EDGES,
                      **SLAB_STATIC)
    nz = plate.face_normals()[:, 2]
    per_face = m.face_exitance * m.face_areas
    err_face = m.face_exitance_errors * m.face_areas

    def part(sel):
        return per_face[sel].sum(), math.sqrt(float(np.sum(err_face[sel] ** 2)))

    R, R_e = part(nz < -0.5)
    T, T_e = part(nz > 0.5)
    assert abs(zdiff(R, R_e, s.total_reflectance, s.total_reflectance_stderr)) < Z_MAX
    assert abs(zdiff(T, T_e, s.total_transmittance, s.total_transmittance_stderr)) < Z_MAX
    albedo = ISO["sigma_s"] / (ISO["sigma_a"] + ISO["sigma_s"])
    tau = t * (ISO["sigma_a"] + ISO["sigma_s"])
    sample = iadpython.Sample(a=albedo, b=tau, g=ISO["g"], n=ETA, n_above=1.0, n_below=1.0, quad_pts=16)
    ur1, ut1, _, _ = sample.rt()
    r_sp = ((ETA - 1) / (ETA + 1)) ** 2
    assert abs((R - (float(ur1) - r_sp)) / R_e) < Z_MAX
    assert abs((T - float(ut1)) / T_e) < Z_MAX
