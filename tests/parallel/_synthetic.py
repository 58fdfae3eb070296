"""Synthetic inputs shared by the device-split scripts (_split_checks.py,
_multiprocess_checks.py; run as scripts, so imported by module name).

- :func:`noisy_dipole_profiles`: classical-dipole profiles (Jensen et al.
  2001, ``scatter.profile("dipole")``) at random σa, σs′ with 1 % Gaussian
  noise, the batched fits' input.
- :func:`sphere_points`: points uniform on a sphere, the tree gather's
  samples and shading points."""

import jax.numpy as jnp
import numpy as np

from birefjax import scatter

RADII = np.geomspace(0.2, 8.0, 12)  # mm
ETA = 1.4


def noisy_dipole_profiles(n: int, seed: int = 0):
    """``(r, R, sigma_a, sigma_s_prime)``: ``R`` ``(n, 12)`` dipole profiles
    at σa ~ U(0.01, 0.05), σs′ ~ U(0.6, 1.6) mm⁻¹, η = 1.4, times 1 + 0.01 N(0, 1)."""
    rng = np.random.default_rng(seed)
    sa, sp = rng.uniform(0.01, 0.05, n), rng.uniform(0.6, 1.6, n)
    prof = scatter.profile("dipole")
    R = np.stack([np.asarray(prof(jnp.asarray(RADII), a, s, ETA)) for a, s in zip(sa, sp, strict=True)])
    return RADII, R * (1 + 0.01 * rng.standard_normal(R.shape)), sa, sp


def sphere_points(n: int, seed: int, radius: float = 20.0):
    """``(n, 3)`` float32 points uniform on a sphere of ``radius`` mm."""
    v = np.random.default_rng(seed).standard_normal((n, 3))
    return (radius * v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)
