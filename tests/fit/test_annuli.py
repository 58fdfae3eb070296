"""Annulus-averaged fits (birefjax.fit.annuli): the averaging against scipy
quadrature of the same profile, and a fit of annulus means that the
point-value fit gets wrong."""

import numpy as np
import pytest
from scipy import integrate

from birefjax.errors import InputError
from birefjax.fit import fit_profile
from birefjax.fit.annuli import annulus_averaged, annulus_nodes
from birefjax.fit.models import get_model
from birefjax.scatter import dipole_profile


def test_annulus_means_against_quadrature():
    """4-node Gauss–Legendre in ln r against scipy.quad of ∫R 2πr dr / area
    for the dipole (σa = 0.01, σs′ = 1, η = 1.3), an inner disc and annuli
    up to ×3 wide: relative error < 2e-4 (< 1e-5 for ×1.2 annuli)."""
    edges = np.array([0.0, 0.05, 0.06, 0.2, 0.6, 1.8, 2.16, 6.0])
    m = annulus_averaged(get_model("dipole"), edges)
    p = {"sigma_a": 0.01, "sigma_s_prime": 1.0, "eta": 1.3}
    got = np.asarray(m.fn(p, np.sqrt(edges[1:] * np.maximum(edges[:-1], 1e-3))), np.float64)
    f = lambda r: float(dipole_profile(r, 0.01, 1.0, 1.3)) * 2 * np.pi * r
    ref = np.array([integrate.quad(f, lo, hi, epsrel=1e-10, limit=200)[0] / (np.pi * (hi * hi - lo * lo))
                    for lo, hi in zip(edges[:-1], edges[1:], strict=True)])
    rel = np.abs(got / ref - 1)
    assert rel.max() < 2e-4, rel
    assert rel[[1, 5]].max() < 1e-5, rel  # the ×1.2 annuli
    nodes, w = annulus_nodes(edges)
    np.testing.assert_allclose(w.sum(-1), 1.0, rtol=1e-12)
    assert np.all((nodes >= edges[:-1, None]) & (nodes <= edges[1:, None]))
    with pytest.raises(InputError, match="r_edges"):
        annulus_nodes([0.1, 0.05, 0.2])


def test_fit_of_annulus_means_is_unbiased():
    """Noise-free annulus means of the dipole (30 bins over 0.05–10 mm, the
    fit_bias grid, α′ = 0.99): fitted with r_edges both coefficients come
    back within 1e-3; the geometric-centre point fit is off by > 0.5 % in σa."""
    sa, sp, eta = 0.01, 0.99, 1.3
    edges = np.geomspace(0.05, 10.0, 31)
    centres = np.sqrt(edges[1:] * edges[:-1])
    nodes, w = annulus_nodes(edges, 16)
    y = np.sum(w * np.asarray(dipole_profile(nodes, sa, sp, eta), np.float64), axis=-1)
    s = 0.01 * y
    good = fit_profile(centres, y, s, model="dipole", fixed={"eta": eta}, r_edges=edges)
    point = fit_profile(centres, y, s, model="dipole", fixed={"eta": eta})
    for name, truth in (("sigma_a", sa), ("sigma_s_prime", sp)):
        assert abs(float(good.params[name]) / truth - 1) < 1e-3, (name, good.params)
    assert abs(float(point.params["sigma_a"]) / sa - 1) > 5e-3
    with pytest.raises(InputError, match="r_edges"):
        fit_profile(centres, y, s, model="dipole", fixed={"eta": eta}, r_edges=edges[:-1])


def test_batch_fit_of_annulus_means():
    """fit_profiles with shared r_edges: three annulus-mean dipole profiles
    (α′ = 0.5, 0.9, 0.99) come back within 1e-3 in σa and σs′."""
    from birefjax.fit import fit_profiles

    eta = 1.3
    edges = np.geomspace(0.05, 10.0, 31)
    centres = np.sqrt(edges[1:] * edges[:-1])
    nodes, w = annulus_nodes(edges, 16)
    truth = [(0.5, 0.5), (0.1, 0.9), (0.01, 0.99)]
    Y = np.stack([np.sum(w * np.asarray(dipole_profile(nodes, sa, sp, eta), np.float64), axis=-1) for sa, sp in truth])
    res = fit_profiles(centres, Y, 0.01 * Y, model="dipole", fixed={"eta": eta}, r_edges=edges, chunk_size=4)
    for b, (sa, sp) in enumerate(truth):
        assert abs(float(res.params["sigma_a"][b]) / sa - 1) < 1e-3, (b, res.params)
        assert abs(float(res.params["sigma_s_prime"][b]) / sp - 1) < 1e-3, (b, res.params)
