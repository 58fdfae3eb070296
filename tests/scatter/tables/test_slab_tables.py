"""The finite-thickness tables (``scatter.tables.slab_table_pair``, ``SlabTable``).

References: adding-doubling totals (S. A. Prahl's adding-doubling method,
iadpython, 32 quadrature points; test-only) at (α′, d̃, η) between the
thickness and η nodes; an independent slab walk with absorption
(``simulate_slab(..., thickness=..., tally_far_face=True)``, another key) for
the radial T(r) and R(r) in annuli; today's half-space table for the thick
limit. Cases use g = 0 around η = 1.6 (the shipped seed cup's tables).
"""

import math

import iadpython
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.errors import InputError
from birefjax.medium import Medium
from birefjax.montecarlo import simulate_slab
from birefjax.scatter.tables import (
    SLAB_FORMAT,
    ProfileTable,
    SlabTable,
    load_slab_grid,
    slab_ballistic,
    slab_table_dir,
    slab_table_pair,
    slab_table_pair_at,
    slab_table_totals,
    table_dir,
    table_filename,
    tabulated_profile,
)

SEED_TABLE = slab_table_dir() / table_filename(0.0, 1.6)


def _adding_doubling(albedo_prime, d_tilde, g, eta):
    """(R, T) per entering power without the specular and ballistic parts."""
    sa, sp = 1 - albedo_prime, albedo_prime
    st = sa + sp / (1 - g)
    s = iadpython.Sample(a=sp / (1 - g) / st, b=d_tilde, g=g, n=eta, n_above=1.0, n_below=1.0, quad_pts=32)
    ur1, ut1, _, _ = s.rt()
    r_sp = ((eta - 1) / (eta + 1)) ** 2
    R0, T0 = slab_ballistic(sa, sp, eta, d_tilde / st, g=g)
    return (float(ur1) - r_sp) / (1 - r_sp) - float(R0), float(ut1) / (1 - r_sp) - float(T0)


# ---------------------------------------------------------------- format
def test_shipped_seed_tables_load_with_provenance_and_supplement():
    grid = load_slab_grid()
    assert {0.0} <= set(grid.g_values.tolist()) and {1.6, 1.7} <= set(grid.eta_values.tolist())
    t = SlabTable.load(SEED_TABLE, g=0.0, eta=1.6)
    assert t.thickness[0] == pytest.approx(0.25) and t.thickness[-1] == pytest.approx(64.0)
    for i, (R, T) in enumerate(zip(t.reflect, t.transmit, strict=True)):
        prov = t.provenance_list[i]
        assert prov["thickness_mfp"] == pytest.approx(t.thickness[i]) and prov["n_photons"] == R.n_photons
        assert {"seed", "git", "versions", "key_data", "built_utc"} <= set(prov)
        assert R.few_n_photons > 0 and T.few_n_photons == R.few_n_photons and R.few_k_max == 64
        assert R.counts.sum() + T.counts.sum() + R.truncated <= R.n_photons
    # R + T + ballistic ≈ 1 at σa = 0 (truncated photons aside)
    R, T = t.reflect[0], t.transmit[0]
    R0, T0 = slab_ballistic(0.0, 1.0, 1.6, 0.25)
    assert (R.counts.sum() + T.counts.sum()) / R.n_photons + float(R0 + T0) == pytest.approx(1.0, abs=5e-3)


def test_round_trip_and_format_errors(tmp_path):
    t = SlabTable.load(SEED_TABLE)
    p = tmp_path / "x.npz"
    p.write_bytes(t.to_bytes())
    u = SlabTable.load(p)
    np.testing.assert_array_equal(u.thickness, t.thickness)
    for a, b in zip(t.reflect + t.transmit, u.reflect + u.transmit, strict=True):
        np.testing.assert_array_equal(a.counts, b.counts)
        np.testing.assert_array_equal(a.few_counts, b.few_counts)
        assert a.provenance_dict == b.provenance_dict
    one = SlabTable.merge([t.node(3), t.node(1)])
    assert list(one.thickness) == [t.thickness[1], t.thickness[3]]
    # a half-space table is refused by the slab loader, a slab table by the half-space loader
    with pytest.raises(InputError, match="half-space"):
        SlabTable.load(table_dir() / table_filename(0.0, 1.6))
    with pytest.raises(InputError, match="lacks"):
        ProfileTable.load(SEED_TABLE)
    d = dict(np.load(SEED_TABLE))
    assert str(d["format"]) == SLAB_FORMAT

    def broken(name, **change):
        q = tmp_path / name
        e = {k: v for k, v in d.items() if k not in change or change[k] is not None}
        e.update({k: v for k, v in change.items() if v is not None})
        with open(q, "wb") as f:
            np.savez_compressed(f, **e)
        with pytest.raises(InputError) as err:
            SlabTable.load(q)
        assert name in str(err.value) and "\n" not in str(err.value)
        return str(err.value)

    assert "lacks T_counts" in broken("a.npz", T_counts=None)
    assert "format" in broken("b.npz", format=np.array("birefjax-slab-table/0"))
    assert "increasing" in broken("c.npz", thickness=d["thickness"][::-1].copy())
    assert "nodes" in broken("d.npz", n_photons=d["n_photons"][:-1])
    assert "few" in broken("e.npz", R_few_counts=None)
    assert "exceed" in broken("f.npz", T_counts=d["R_counts"])  # each face fits, both do not
    with pytest.raises(InputError, match="built for eta"):
        SlabTable.load(SEED_TABLE, eta=1.5)


# ---------------------------------------------------------------- against references
@pytest.mark.parametrize("albedo_prime, d_tilde, eta, g", [
    (0.9, 0.7, 1.6, 0.0), (0.99, 2.83, 1.65, 0.0), (0.999, 11.3, 1.6, 0.0), (0.5, 1.4, 1.7, 0.0), (0.3, 0.35, 1.65, 0.0),
    (0.99, 45.0, 1.6, 0.0), (0.9, 2.83, 1.6, 0.9), (0.999, 100.0, 1.6, 0.9),
])
def test_totals_against_adding_doubling(albedo_prime, d_tilde, eta, g):
    """Between thickness nodes (and between η nodes at 1.65): R_d within 1.5 %,
    T_d within 2 % where T_d ≥ 0.01 (measured ≤ 1.4 %, papers/slab-tables.md)."""
    R_ad, T_ad = _adding_doubling(albedo_prime, d_tilde, g, eta)
    sa, sp = 1 - albedo_prime, albedo_prime
    R, T = slab_table_totals(sa, sp, eta, d_tilde / (sa + sp / (1 - g)), g=g)
    assert float(R) == pytest.approx(R_ad, rel=0.015)
    if T_ad >= 0.01:
        assert float(T) == pytest.approx(T_ad, rel=0.02)
    else:
        assert abs(float(T) - T_ad) < 1e-3


def _annulus_means(f, edges):
    """Annulus averages of a radial density ``f`` (trapezoid in ln r, 64 nodes per annulus)."""
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        r = np.geomspace(lo, hi, 64)
        v = np.asarray(f(jnp.asarray(r, jnp.float32)), np.float64)
        out.append(np.trapezoid(2 * np.pi * r * r * v, np.log(r)) / (np.pi * (hi * hi - lo * lo)))
    return np.array(out)


def test_radial_profiles_against_an_independent_walk_with_absorption():
    """σa = 0.02, σs = 1 mm⁻¹, g = 0, η = 1.6, d = 3 mm (d̃ = 3.06, between nodes):
    T(r) and R(r) (k ≥ 1) in annuli of 0.3 … 12 mm against a walk with
    absorption (another key, 60 000 photons): |z| < 4 with the table's 2 %
    noise added, rms z < 2."""
    sa, ss, eta, d = 0.02, 1.0, 1.6, 3.0
    edges = np.array([0.3, 0.6, 1.2, 2.4, 4.8, 12.0])
    tr = np.concatenate([[0.0], edges, [1e30]])
    n = 60_000
    res = simulate_slab(jax.random.key(2026), Medium(sa, ss, 0.0, n_o=eta), n_photons=n, thickness=d,
                        r_edges=[0.0, 1.0], map_pixels=1, batch=1024, tally_r_edges=tr,
                        tally_k_edges=[1, 2, 1 << 20], tally_far_face=True, progress=False)
    w0 = 1 - float(res.specular)
    area = np.pi * (edges[1:] ** 2 - edges[:-1] ** 2)
    zs = []
    for h, face in ((res.far_interaction_tally, 1), (res.interaction_tally, 0)):
        s1, s2 = h[1:-1, :, 0].sum(axis=1), h[1:-1, :, 1].sum(axis=1)
        mc = s1 / (n * w0 * area)
        err = np.sqrt(np.maximum(s2 / n - (s1 / n) ** 2, 0) / n) / (w0 * area)
        tab = _annulus_means(lambda r, face=face: slab_table_pair(r, sa, ss, eta, d)[face], edges)
        z = (tab - mc) / np.sqrt(err**2 + (0.02 * tab) ** 2)
        assert np.all(np.abs(z) < 4), (face, tab, mc, z)
        zs.append(z)
    assert float(np.sqrt(np.mean(np.concatenate(zs) ** 2))) < 2


def test_thick_limit_is_the_half_space_table():
    """A slab of 10⁴ mm: R(r) = today's half-space ``tabulated_profile`` (total;
    its exact single part against the tables' k = 1 column: within 3 %), T ≈ 0;
    at the last node the two joins meet (continuity)."""
    r = jnp.geomspace(0.05, 10.0, 12).astype(jnp.float32)
    for sa in (0.1, 0.01):
        R, T = slab_table_pair(r, sa, 1.0, 1.6, 1e4)
        ref = tabulated_profile(r, sa, 1.0, 1.6)
        np.testing.assert_allclose(np.asarray(R), np.asarray(ref), rtol=0.03)
        assert float(jnp.max(T / R)) < 1e-6
        d_last = 64.0 / (sa + 1.0)
        lo = slab_table_pair(r, sa, 1.0, 1.6, d_last * (1 - 1e-5))
        hi = slab_table_pair(r, sa, 1.0, 1.6, d_last * (1 + 1e-5))
        for a, b in zip(lo, hi, strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-3)


# ---------------------------------------------------------------- JAX behaviour
def test_jit_vmap_grad_and_dtype():
    r = jnp.asarray([0.2, 1.0, 4.0], jnp.float32)
    f = lambda sa, sp, d: slab_table_pair(r, sa, sp, 1.6, d)
    R, T = f(0.01, 0.714, 3.0)
    Rj, Tj = jax.jit(f)(0.01, 0.714, 3.0)
    np.testing.assert_allclose(np.asarray(Rj), np.asarray(R), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(Tj), np.asarray(T), rtol=1e-5)
    # vmap over the thickness = the broadcast call = one call per thickness
    ds = jnp.asarray([0.2, 3.0, 40.0, 300.0], jnp.float32)  # below the first node, between, beyond the last
    Rv, Tv = jax.vmap(lambda d: f(0.01, 0.714, d))(ds)
    Rb, Tb = slab_table_pair(r, 0.01, 0.714, 1.6, ds[:, None])
    assert Rb.shape == (4, 3)
    np.testing.assert_allclose(np.asarray(Rb), np.asarray(Rv), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(Tb), np.asarray(Tv), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(Rv[1]), np.asarray(R), rtol=1e-5)
    # gradients in σa, σs′ and thickness: finite everywhere, the thickness one not zero
    jac = jax.jit(jax.vmap(jax.jacfwd(lambda sa, sp, d: jnp.stack([jnp.sum(x) for x in f(sa, sp, d)]),
                                      argnums=(0, 1, 2)), in_axes=(None, None, 0)))(0.01, 0.714, ds)
    for x in jac:
        assert bool(jnp.all(jnp.isfinite(x))), jac
    assert bool(jnp.all(jac[2] != 0))
    # traced η (all corners, clamped to the grid) agrees with the concrete one
    Re, _ = jax.jit(lambda e: slab_table_pair(r, 0.01, 0.714, e, 3.0))(jnp.float32(1.65))
    Rc, _ = slab_table_pair(r, 0.01, 0.714, 1.65, 3.0)
    np.testing.assert_allclose(np.asarray(Re), np.asarray(Rc), rtol=1e-4)
    with jax.enable_x64():
        R64, T64 = slab_table_pair(jnp.asarray([1.0], jnp.float64), 0.01, 0.714, 1.6, 3.0)
        assert R64.dtype == jnp.float64 and T64.dtype == jnp.float64
        assert float(R64[0]) == pytest.approx(float(R[1]), rel=1e-4)


def _as_g(table, g):
    """A copy of ``table`` labelled with another g (a stand-in for a grid with a hole)."""
    import dataclasses

    fix = lambda ts: tuple(dataclasses.replace(t, g=g) for t in ts)
    return dataclasses.replace(table, g=g, reflect=fix(table.reflect), transmit=fix(table.transmit))


def test_missing_table_and_range_errors(tmp_path):
    """Outside the grid, or next to a (g, η) not built: one line naming the
    missing table and the command that builds it."""
    seed = SlabTable.load(SEED_TABLE)
    (tmp_path / SEED_TABLE.name).write_bytes(SEED_TABLE.read_bytes())
    (tmp_path / table_filename(0.0, 1.7)).write_bytes((slab_table_dir() / table_filename(0.0, 1.7)).read_bytes())
    (tmp_path / table_filename(0.5, 1.6)).write_bytes(_as_g(seed, 0.5).to_bytes())  # (0.5, 1.7) is missing
    with pytest.raises(InputError) as e:
        slab_table_pair_at(1.0, 0.01, 1.0, 1.65, 3.0, g=0.25, folder=tmp_path)
    msg = str(e.value)
    assert "g = 0.5, eta = 1.7 is not built" in msg and "configs/slab_tables.toml" in msg and "\n" not in msg
    with pytest.raises(InputError, match="outside the slab table grid"):
        slab_table_pair_at(1.0, 0.01, 1.0, 1.75, 3.0, folder=tmp_path)
    with pytest.raises(InputError, match="thickness"):
        slab_table_pair(1.0, 0.01, 1.0, 1.6, 0.0)
    with pytest.raises(InputError, match="outside"):
        slab_table_pair(1.0, 0.01, 1.0, 1.6, 3.0, g=0.97)
    assert math.isfinite(float(slab_table_pair(1.0, 0.01, 1.0, 1.6, 3.0)[1]))


def test_log_profile_rows_is_log_profile_at():
    """The per-material kernel's radius read (``bins.log_profile_rows``: each table's nodes by
    index) gives :func:`log_profile_at`'s values (which broadcast the nodes first), on shipped slab
    tables of every (g, η) slot and thickness, r from 0 to beyond the last node."""
    from birefjax.scatter.tables.bins import (
        log_profile_at,
        log_profile_nodes,
        log_profile_rows,
        take_tables,
    )
    from birefjax.scatter.tables.slab_pair import slab_arrays

    grid, A = slab_arrays(None, None, "float32", None)
    assert np.all(np.diff(np.asarray(A.log_node), axis=-1) >= 0)  # every table's nodes sorted: searchsorted's precondition
    sub = take_tables(A, jnp.arange(0, A.log_node.shape[0], 11))  # every 11th table: all slots, thin to thick
    nodes, slopes = log_profile_nodes(sub, jnp.float32(math.log(0.98)))
    rho = jnp.concatenate([jnp.zeros(1), jnp.geomspace(1e-3, 2e3, 60)]).astype(jnp.float32)
    a = log_profile_at(sub.log_node, nodes, slopes, rho[:, None])
    b = log_profile_rows(sub.log_node, nodes, slopes, rho)
    assert b.shape == (rho.size, sub.log_node.shape[0])
    np.testing.assert_allclose(b, a, rtol=1e-6, atol=1e-6)


@pytest.mark.slow  # ≈ 40 s at load 8 (two compiles); the default twin: test_log_profile_rows_is_log_profile_at
def test_pair_rows_at_an_eta_node_are_the_four_corner_blend():
    """``pair_rows(..., eta_node=j)`` (the per-sample-η kernel's rows: the two g corners at
    the grid's η node j only, each corner's used tables only) equals the 4-corner (g, η) blend
    evaluated at η = that node's value (its upper η corners have weight 0), off a g node."""
    from birefjax.scatter.tables.slab_pair import pair_rows, slab_arrays

    grid, A = slab_arrays(None, None, "float32", None)
    _, A_front = slab_arrays(None, None, "float32", None, "multiple")
    r = jnp.asarray([0.0, 0.3, 1.0, 4.0, 20.0], jnp.float32)
    dt = jnp.asarray([0.1, 1.0, 3.0, 40.0, 2000.0], jnp.float32)
    sa, sp, g = jnp.float32(0.014), jnp.float32(0.7), jnp.float32(0.3)
    blend_of = jax.jit(lambda e: pair_rows(grid, A, A_front, r, dt, sa, sp, e, g))
    rows_of = jax.jit(lambda e, j: pair_rows(grid, A, A_front, r, dt, sa, sp, e, g, eta_node=j))
    for j in (3, grid.eta_values.size - 1):  # an inner node and the last (cell weight 1 from below)
        eta = jnp.asarray(grid.eta_values[j], jnp.float32)
        blend, rows = blend_of(eta), rows_of(eta, jnp.int32(j))
        assert rows.shape == (2, dt.size, r.size)
        np.testing.assert_allclose(rows, blend, rtol=1e-6, atol=1e-6)
