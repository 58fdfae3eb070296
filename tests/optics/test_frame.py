"""The flat-surface frame (birefjax.optics.frame): hand-worked vectors."""

import math

import jax
import jax.numpy as jnp
import numpy as np

from birefjax.optics.frame import (
    beam_direction,
    map_edges,
    optic_axis_from_angles,
    pixel_centres,
    to_walk_frame,
)


def test_beam_direction_host_and_traced():
    """d = (sin i, 0, −cos i): a Python number is the correctly rounded
    float64 direction, a traced angle the jnp one (and differentiable)."""
    i = math.radians(30.0)
    np.testing.assert_array_equal(np.asarray(beam_direction(i)), np.asarray(jnp.asarray([math.sin(i), 0.0, -math.cos(i)])))
    np.testing.assert_allclose(np.asarray(jax.jit(beam_direction)(jnp.asarray(i))), [0.5, 0.0, -math.sqrt(0.75)], rtol=1e-6)
    dz = jax.grad(lambda t: beam_direction(t)[2])(jnp.asarray(i))
    np.testing.assert_allclose(float(dz), math.sin(i), rtol=1e-6)  # d(−cos i)/di


def test_axis_from_angles_and_mirror():
    """θ = 90°, φ = 90° is +y; the walk-frame mirror flips only z, is its own
    inverse and keeps the type (JAX in → JAX out, else float64 NumPy)."""
    np.testing.assert_allclose(np.asarray(optic_axis_from_angles(math.pi / 2, math.pi / 2)), [0.0, 1.0, 0.0], atol=1e-7)
    v = np.array([[0.3, -0.2, 0.9], [0.0, 0.0, -1.0]])
    w = to_walk_frame(v)
    np.testing.assert_array_equal(w, [[0.3, -0.2, -0.9], [0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(to_walk_frame(w), v)
    assert v[0, 2] == 0.9  # input untouched
    j = to_walk_frame(jnp.asarray([1.0, 2.0, 3.0], jnp.float32))
    assert isinstance(j, jax.Array) and j.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(j), [1.0, 2.0, -3.0])
    np.testing.assert_array_equal(to_walk_frame((1, 0, 1)), [1.0, 0.0, -1.0])
    # the renderer's beam is the walk's (sin i, 0, cos i)
    np.testing.assert_allclose(np.asarray(to_walk_frame(beam_direction(0.25))), [math.sin(0.25), 0.0, math.cos(0.25)], rtol=1e-7)


def test_map_grid():
    """4 cells on [−2, 2]: edges −2 … 2, centres ±0.5, ±1.5, the same cells."""
    e = map_edges(2.0, 4)
    np.testing.assert_array_equal(e, [-2.0, -1.0, 0.0, 1.0, 2.0])
    c = np.asarray(pixel_centres(2.0, 4))
    np.testing.assert_array_equal(c, [-1.5, -0.5, 0.5, 1.5])
    np.testing.assert_allclose(c, 0.5 * (e[1:] + e[:-1]))
