"""The homogeneous uniaxial scattering medium shared by every model.

A :class:`Medium` is an ``equinox.Module`` (a pytree of arrays): changing its
values never recompiles a jitted function, and every field is differentiable.
Per-channel fields have shape ``(ch,)`` (RGB or spectral bands) or are scalars
that broadcast.

Birefringence is stored as ``(n_o, delta_n)`` with ``n_e = n_o + delta_n``
(tiny Δn stays exact in float32; see shared/reference/uniaxial.md §4.1).
``delta_n == 0`` is the isotropic medium of index ``n_o``.
"""

import equinox as eqx
import jax.numpy as jnp

from ._numerics import as_float, safe_normalize

_CHANNEL_FIELDS = ("sigma_a", "sigma_s", "g", "n_o", "delta_n", "n_outside")


class Medium(eqx.Module):
    """Homogeneous, possibly birefringent, scattering medium.

    **Attributes** (mm⁻¹ for coefficients):

    - ``sigma_a``: absorption coefficient σa, mm⁻¹, shape ``(ch,)`` or scalar.
    - ``sigma_s``: scattering coefficient σs, mm⁻¹.
    - ``g``: Henyey–Greenstein mean cosine, ``|g| < 1``.
    - ``n_o``: ordinary refractive index (``eta`` of an isotropic medium).
    - ``delta_n``: birefringence Δn = n_e − n_o (0 → isotropic).
    - ``optic_axis``: unit optic axis ``(3,)`` in world coordinates (sign irrelevant).
    - ``n_outside``: index of the surrounding isotropic medium (1 for air).
    """

    sigma_a: jnp.ndarray
    sigma_s: jnp.ndarray
    g: jnp.ndarray
    n_o: jnp.ndarray
    delta_n: jnp.ndarray
    optic_axis: jnp.ndarray
    n_outside: jnp.ndarray

    def __init__(
        self,
        sigma_a,
        sigma_s,
        g=0.0,
        n_o=1.0,
        delta_n=0.0,
        optic_axis=(0.0, 0.0, 1.0),
        n_outside=1.0,
    ):
        self.sigma_a = as_float(sigma_a)
        dtype = self.sigma_a.dtype
        self.sigma_s = as_float(sigma_s, dtype)
        self.g = as_float(g, dtype)
        self.n_o = as_float(n_o, dtype)
        self.delta_n = as_float(delta_n, dtype)
        self.optic_axis = safe_normalize(as_float(optic_axis, dtype))
        self.n_outside = as_float(n_outside, dtype)

    @classmethod
    def from_reduced(cls, sigma_a, sigma_s_prime, g=0.0, **kw):
        """Build from the reduced scattering coefficient σs′ = σs (1 − g)."""
        g_arr = as_float(g)
        return cls(sigma_a, as_float(sigma_s_prime) / (1 - g_arr), g, **kw)

    @property
    def channel_shape(self) -> tuple:
        """Channel shape: the shapes of every per-channel field broadcast
        (``()`` grey, ``(3,)`` RGB, ``(bands,)`` spectral or dispersive)."""
        return jnp.broadcast_shapes(*(jnp.shape(getattr(self, f)) for f in _CHANNEL_FIELDS))

    def channels(self, shape=None) -> "Medium":
        """This medium with every per-channel field (σa, σs, g, n_o, Δn,
        n_outside) broadcast to ``shape`` (default :attr:`channel_shape`);
        the optic axis is left as is. The one per-channel adapter of the
        package: vmap over channels takes its fields at axis 0. Values are
        not recomputed (the fields are broadcast, not re-normalised), so
        derived quantities (σs′, σt, ...) are bit-identical per channel."""
        shape = self.channel_shape if shape is None else tuple(shape)
        vals = tuple(jnp.broadcast_to(getattr(self, f), shape) for f in _CHANNEL_FIELDS)
        return eqx.tree_at(lambda m: tuple(getattr(m, f) for f in _CHANNEL_FIELDS), self, vals)

    def channel(self, i) -> "Medium":
        """Channel ``i`` of this medium: a grey medium whose per-channel fields
        are those of :meth:`channels` at index ``i`` (values copied, not
        recomputed); the optic axis as is."""
        m = self.channels()
        return eqx.tree_at(lambda m: tuple(getattr(m, f) for f in _CHANNEL_FIELDS), m, tuple(getattr(m, f)[i] for f in _CHANNEL_FIELDS))

    def with_indices(self, n_o, delta_n) -> "Medium":
        """This medium with ``n_o`` and ``delta_n`` replaced (e.g. one band of
        a dispersive medium); nothing else is recomputed."""
        return eqx.tree_at(lambda m: (m.n_o, m.delta_n), self, (jnp.asarray(n_o, self.n_o.dtype), jnp.asarray(delta_n, self.delta_n.dtype)))

    @property
    def n_e(self):
        """Extraordinary principal index n_e = n_o + Δn."""
        return self.n_o + self.delta_n

    @property
    def eta(self):
        """Relative index of the ordinary wave, n_o / n_outside."""
        return self.n_o / self.n_outside

    @property
    def sigma_t(self):
        """Extinction coefficient σt = σa + σs, mm⁻¹."""
        return self.sigma_a + self.sigma_s

    @property
    def albedo(self):
        """Single-scattering albedo α = σs / σt."""
        return self.sigma_s / self.sigma_t

    @property
    def sigma_s_prime(self):
        """Reduced scattering coefficient σs′ = σs (1 − g), mm⁻¹."""
        return self.sigma_s * (1 - self.g)

    @property
    def sigma_t_prime(self):
        """Reduced extinction σt′ = σa + σs′, mm⁻¹."""
        return self.sigma_a + self.sigma_s_prime

    @property
    def albedo_prime(self):
        """Reduced albedo α′ = σs′ / σt′."""
        return self.sigma_s_prime / self.sigma_t_prime
