r"""The radial-profile interface: what every registered profile answers.

A profile is the surface exitance $R(r)$ (mm⁻², per unit power entering) of a
normally incident pencil beam on a semi-infinite medium, at distance r (mm)
from the entry point, for coefficients σa, σs′ (mm⁻¹), relative index η and
HG mean cosine g. :class:`Profile` is the abstract interface (equinox's
"abstract or final" pattern: the concrete profiles are final subclasses):

- ``value(r, sigma_a, sigma_s_prime, eta, *, g=0.0, **knobs)`` → R(r); the
  object is also callable with the same arguments (the registry's function
  signature, ``scatter.profile(name)(r, …)``).
- ``total(sigma_a, sigma_s_prime, eta, *, g=0.0, **knobs)`` →
  $\int_0^\infty 2\pi r R\,dr$ (default: composite Gauss–Legendre in log ρ).
- ``pair_kernel(sigma_a, sigma_s_prime, eta, *, g=0.0)`` → :class:`PairKernel`
  for the dense gather (one material; η a scalar when every sample shares
  it, else one value per sample).
- ``radial_kernel(sigma_a, sigma_s_prime, eta, *, g=0.0)`` →
  :class:`PairKernel` in r for the tree gather (its per-sample arguments are
  averaged per cluster, so they must be smooth in η).
- ``static_knobs``: the keyword knobs that change shapes or control flow.

The gathers (``birefjax.render.gather``) ask the profile for its kernel and
never look at its name: a profile that hoists material-only work out of the
pair loop (the dipole's constants, a table's 1-D slice) says so in its
kernel, the others get the generic one (the value, pair by pair).
"""

import abc
import functools
from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import promote_floats

__all__ = ["PairKernel", "Profile", "FunctionProfile"]


class PairKernel(NamedTuple):
    r"""One material's profile in the form a gather sums.

    $M_i = \sum_j (s\,w_j)\,k(d_{ij}, a_j)$ with ``fn`` = k, ``args`` = the
    per-sample arguments a_j (scalars broadcast to every sample, or
    ``(M,)`` arrays; ``()``: none), ``weight_scale`` = s (a material-only
    factor folded into the weights, None: 1) and ``squared`` whether k takes
    the squared distance d² (mm²) instead of d (mm).
    """

    fn: Callable
    args: tuple = ()
    weight_scale: object = None
    squared: bool = False

    def weigh(self, weights):
        """The weights the kernel multiplies: s·w (unchanged when s is None)."""
        return weights if self.weight_scale is None else weights * self.weight_scale

    def per_sample(self, m: int) -> tuple:
        """``args`` broadcast to ``(m,)`` each (the gathers' per-sample form)."""
        return tuple(jnp.broadcast_to(a, (m,)) for a in self.args)


@functools.lru_cache(maxsize=4)
def _log_nodes(n_per_decade, lo, hi):
    # composite Gauss–Legendre on log ρ over [10^lo, 10^hi], 8 nodes per panel
    x, w = np.polynomial.legendre.leggauss(8)
    edges = np.linspace(lo, hi, int((hi - lo) * n_per_decade) + 1)
    t = (0.5 * (edges[1:, None] - edges[:-1, None]) * (x[None] + 1) + edges[:-1, None]).ravel()
    wt = (0.5 * (edges[1:, None] - edges[:-1, None]) * w[None]).ravel()
    rho = 10.0**t
    return rho, wt * rho * np.log(10.0)  # dρ = ρ ln10 dt


def quadrature_total(fn, sigma_a, sigma_s_prime, eta, *, g=0.0, **knobs):
    r"""$\int_0^\infty 2\pi r R(r)\,dr$ of ``fn`` by composite Gauss–Legendre in
    log(r σt′) over [1e-6, 1e4] (relative error < 1e-4 for σa/σt′ ≥ 1e-4,
    tested against scipy quad for ``"pbd"``; for weaker absorption the tail
    beyond 1e4 mean free paths is missed)."""
    sigma_a, sigma_s_prime, eta = promote_floats(sigma_a, sigma_s_prime, eta)
    st = sigma_a + sigma_s_prime
    rho, w = _log_nodes(6, -6.0, 4.0)
    dtype = jnp.result_type(st)
    rho = jnp.asarray(rho, dtype)
    w = jnp.asarray(w, dtype)
    # R(r) dr 2πr with r = ρ/σt′: the σt′² of R cancels.
    vals = jax.vmap(lambda x: fn(x / st, sigma_a, sigma_s_prime, eta, g=g, **knobs))(rho)
    return jnp.sum(w * 2 * np.pi * rho * vals, axis=0) / (st * st)


class Profile(eqx.Module):
    """Abstract radial profile (module docstring): ``value`` is abstract,
    ``total`` and the kernels have generic defaults that a final subclass
    may replace by faster forms of the same function."""

    name: str = eqx.field(static=True)
    static_knobs: tuple = eqx.field(static=True)

    @abc.abstractmethod
    def value(self, r, sigma_a, sigma_s_prime, eta, *, g=0.0, **knobs):
        """R(r) in mm⁻² (broadcasts)."""

    def __call__(self, r, sigma_a, sigma_s_prime, eta, *, g=0.0, **knobs):
        return self.value(r, sigma_a, sigma_s_prime, eta, g=g, **knobs)

    def total(self, sigma_a, sigma_s_prime, eta, *, g=0.0, **knobs):
        """Plane integral of :meth:`value` (:func:`quadrature_total`)."""
        return quadrature_total(self.value, sigma_a, sigma_s_prime, eta, g=g, **knobs)

    def pair_kernel(self, sigma_a, sigma_s_prime, eta, *, g=0.0) -> PairKernel:
        """The value pair by pair, η a per-sample argument (generic form)."""
        return PairKernel(lambda r, e: self.value(r, sigma_a, sigma_s_prime, e, g=g), (eta,))

    def radial_kernel(self, sigma_a, sigma_s_prime, eta, *, g=0.0) -> PairKernel:
        """The tree gather's kernel in r; generic form as :meth:`pair_kernel`."""
        return PairKernel(lambda r, e: self.value(r, sigma_a, sigma_s_prime, e, g=g), (eta,))


class FunctionProfile(Profile):
    """A profile given by functions (:func:`birefjax.scatter.register_profile`).

    ``fn(r, σa, σs′, η, *, g, **knobs)`` the value; ``total_fn`` its plane
    integral or None (quadrature); ``pair_hook(σa, σs′, η, *, g)`` →
    ``(kernel(r², *args), args)`` and ``radial_hook(σa, σs′, *, g, eta=None)``
    → ``kernel(r, η)`` (``kernel(r)`` for a given scalar η): optional forms
    with the material-only work done once (e.g. ``"mc_table"``'s 1-D table).
    """

    fn: Callable = eqx.field(static=True)
    total_fn: Callable | None = eqx.field(static=True, default=None)
    pair_hook: Callable | None = eqx.field(static=True, default=None)
    radial_hook: Callable | None = eqx.field(static=True, default=None)

    def value(self, r, sigma_a, sigma_s_prime, eta, *, g=0.0, **knobs):
        return self.fn(r, sigma_a, sigma_s_prime, eta, g=g, **knobs)

    def total(self, sigma_a, sigma_s_prime, eta, *, g=0.0, **knobs):
        if self.total_fn is None:
            return super().total(sigma_a, sigma_s_prime, eta, g=g, **knobs)
        return self.total_fn(sigma_a, sigma_s_prime, eta, g=g, **knobs)

    def pair_kernel(self, sigma_a, sigma_s_prime, eta, *, g=0.0) -> PairKernel:
        if self.pair_hook is None:
            return super().pair_kernel(sigma_a, sigma_s_prime, eta, g=g)
        kernel, args = self.pair_hook(sigma_a, sigma_s_prime, eta, g=g)
        return PairKernel(kernel, tuple(args), squared=True)

    def radial_kernel(self, sigma_a, sigma_s_prime, eta, *, g=0.0) -> PairKernel:
        if self.radial_hook is None:
            return super().radial_kernel(sigma_a, sigma_s_prime, eta, g=g)
        if jnp.ndim(eta) == 0:  # every sample shares η: the kernel at that η, no per-sample argument
            return PairKernel(self.radial_hook(sigma_a, sigma_s_prime, g=g, eta=eta))
        return PairKernel(self.radial_hook(sigma_a, sigma_s_prime, g=g), (eta,))
