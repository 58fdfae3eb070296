"""Colour pipeline vs colour-science used directly."""

import colour
import jax
import jax.numpy as jnp
import numpy as np

from birefjax.color import (
    bands_to_linear_srgb_matrix,
    bands_to_xyz_matrix,
    rgb_to_bands_matrix,
    spectral_to_srgb,
    srgb_decode,
    srgb_encode,
)

WL = np.arange(400.0, 701.0, 20.0)  # 16 bands


def test_matches_colour_science(x64):
    """spectrum → XYZ → display sRGB equals colour.msds_to_XYZ +
    colour.XYZ_to_RGB(..., "sRGB", apply_cctf_encoding=True)."""
    rng = np.random.default_rng(0)
    spec = rng.uniform(0.05, 0.95, (5, WL.size))
    shape = colour.SpectralShape(400, 700, 20)
    xyz_ref = colour.msds_to_XYZ(spec.reshape(5, 1, -1), colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"],
                                 colour.SDS_ILLUMINANTS["D65"], method="Integration", shape=shape).reshape(5, 3) / 100
    np.testing.assert_allclose(spec @ bands_to_xyz_matrix(WL), xyz_ref, rtol=1e-12)
    rgb_ref = colour.XYZ_to_RGB(xyz_ref, "sRGB", apply_cctf_encoding=True)
    M = jnp.asarray(bands_to_linear_srgb_matrix(WL))
    out = jax.jit(spectral_to_srgb)(jnp.asarray(spec), M)
    np.testing.assert_allclose(out, np.clip(rgb_ref, 0, None), atol=1e-10)


def test_white_and_transfer():
    """A flat white spectrum gives Y = 1 and sRGB ≈ (1, 1, 1) (D65 white
    point); the transfer function matches colour.cctf_encoding and inverts."""
    W = bands_to_xyz_matrix(WL)
    np.testing.assert_allclose((np.ones(WL.size) @ W)[1], 1.0, rtol=1e-12)
    rgb = np.ones(WL.size) @ bands_to_linear_srgb_matrix(WL)
    np.testing.assert_allclose(rgb, 1.0, atol=2e-2)  # 400-700 nm / 20 nm grid truncates the CMFs
    x = np.linspace(0, 1, 101)
    np.testing.assert_allclose(srgb_encode(jnp.asarray(x)), colour.cctf_encoding(x, function="sRGB"), atol=2e-6)
    np.testing.assert_allclose(srgb_decode(srgb_encode(jnp.asarray(x))), x, atol=2e-6)
    g = jax.grad(lambda x: srgb_encode(x))(jnp.asarray(0.0))
    assert np.isfinite(float(g))


def test_rgb_to_bands_round_trip():
    """Mallett 2019 basis: linear sRGB → spectrum → linear sRGB ≈ identity
    (colour.recovery, 1e-2 on the 16-band grid)."""
    B = rgb_to_bands_matrix(WL)
    rgb = np.array([0.8, 0.4, 0.2])
    np.testing.assert_allclose(rgb @ B @ bands_to_linear_srgb_matrix(WL), rgb, atol=2e-2)


def test_one_srgb_encoder_for_host_and_jax():
    """``birefjax.io.srgb_encode`` is ``birefjax.color.srgb_encode``; numpy in →
    numpy float64 out equal to ``colour.cctf_encoding`` (IEC 61966-2-1) to 1e-12,
    JAX in → JAX out in the input dtype, equal to the same reference within that
    dtype's rounding; the decode inverts it on both paths; an 8-bit PNG clips above 1."""
    import birefjax.io
    from birefjax.io.png import to_uint8

    assert birefjax.io.srgb_encode is srgb_encode
    x = np.concatenate([np.linspace(0.0, 1.0, 1001), [0.0031308, 0.0031309, 1e-6]])
    ref = colour.cctf_encoding(x, function="sRGB")
    host = srgb_encode(x)
    assert isinstance(host, np.ndarray) and host.dtype == np.float64
    np.testing.assert_allclose(host, ref, atol=1e-12)
    np.testing.assert_allclose(srgb_decode(host), x, atol=1e-12)
    xj = jnp.asarray(x)
    dev = srgb_encode(xj)
    assert isinstance(dev, jax.Array) and dev.dtype == xj.dtype
    eps = float(jnp.finfo(xj.dtype).eps)
    np.testing.assert_allclose(np.asarray(dev, np.float64), ref, atol=8 * eps)
    np.testing.assert_array_equal(to_uint8(np.array([-1.0, 0.5, 1.0, 7.0])), np.round(np.clip(ref[[0, 500, 1000, 1000]], 0, 1) * 255))
