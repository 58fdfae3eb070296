"""Numerically safe building blocks (double-``where`` patterns).

In JAX both branches of ``jnp.where`` are differentiated, so an unused branch
that produces ``inf``/``nan`` poisons gradients. Every helper here substitutes a
harmless argument where the value is not used. All helpers follow the input
dtype; none hard-codes a precision.
"""

import jax.numpy as jnp


def safe_sqrt(x):
    """``sqrt(max(x, 0))`` with a finite (zero) gradient at and below 0."""
    pos = x > 0
    x_safe = jnp.where(pos, x, jnp.ones_like(x))
    return jnp.where(pos, jnp.sqrt(x_safe), jnp.zeros_like(x))


def safe_div(num, den, fallback=0.0):
    """``num / den`` where ``den != 0``, else ``fallback``; gradients stay finite."""
    nz = den != 0
    den_safe = jnp.where(nz, den, jnp.ones_like(den))
    return jnp.where(nz, num / den_safe, fallback)


def norm(v, axis=-1, keepdims=False):
    """Euclidean norm with a zero (not NaN) gradient at the zero vector."""
    return safe_sqrt(jnp.sum(v * v, axis=axis, keepdims=keepdims))


def safe_normalize(v, fallback=None, axis=-1):
    """``v / |v|``; where ``|v| == 0`` return ``fallback`` (default +z)."""
    n2 = jnp.sum(v * v, axis=axis, keepdims=True)
    ok = n2 > 0
    n2_safe = jnp.where(ok, n2, jnp.ones_like(n2))
    if fallback is None:
        fallback = jnp.zeros_like(v).at[..., -1].set(1.0)
    return jnp.where(ok, v / jnp.sqrt(n2_safe), fallback)


def safe_exp_neg(x):
    """``exp(-x)`` for ``x >= 0`` that underflows to 0 without overflow in the
    unused branch (``x`` clamped to the float range's useful part)."""
    return jnp.exp(-jnp.clip(x, 0.0, 1e4))


def any_perpendicular(v):
    """A unit vector perpendicular to unit ``v`` (smooth away from the switch)."""
    ax = jnp.abs(v)
    use_x = ax[..., 0] <= jnp.minimum(ax[..., 1], ax[..., 2])
    use_y = (~use_x) & (ax[..., 1] <= ax[..., 2])
    e = jnp.stack(
        [use_x.astype(v.dtype), use_y.astype(v.dtype), (~use_x & ~use_y).astype(v.dtype)],
        axis=-1,
    )
    return safe_normalize(jnp.cross(v, e))


def default_float():
    """The default float dtype under the current x64 flag."""
    return jnp.zeros(()).dtype


def promote_floats(*xs):
    """Cast all inputs to their common float dtype.

    Python scalars follow the arrays (JAX's weak typing); integers go to the
    default float, so constants derived from one input never carry a
    different precision than the others. Returns a tuple of arrays.
    """
    dt = jnp.result_type(*xs)
    if not jnp.issubdtype(dt, jnp.inexact):
        dt = default_float()
    return tuple(jnp.asarray(x, dt) for x in xs)


def as_float(x, dtype=None):
    """Promote ``x`` to an inexact array (integers go to the default float)."""
    x = jnp.asarray(x)
    if dtype is not None:
        return x.astype(dtype)
    if not jnp.issubdtype(x.dtype, jnp.inexact):
        return x.astype(default_float())
    return x
