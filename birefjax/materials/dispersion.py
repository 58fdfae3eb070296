r"""Dispersion of a medium: its indices evaluated at spectral band centres.

A birefringent crystal's principal indices depend on wavelength (Sellmeier
curves of :mod:`birefjax.materials.crystals`); :func:`dispersive_medium`
turns one :class:`~birefjax.medium.Medium` into a per-band medium whose
``n_o``, ``delta_n`` (and σa, σs) have shape ``(bands,)``, either with the
crystal's own indices or with the medium's indices given at a reference
wavelength and the crystal's dispersion shape.
"""

import jax.numpy as jnp
import numpy as np

from .crystals import birefringence

__all__ = ["DISPERSION_MODES", "dispersive_medium"]

DISPERSION_MODES = ("none", "crystal", "shape")


def dispersive_medium(medium, wavelengths_nm, *, crystal: str | None = None, reference_nm: float = 589.3, mode: str = "shape"):
    r"""``medium`` evaluated at the band centres: a :class:`Medium` whose
    ``n_o``, ``delta_n``, ``sigma_a``, ``sigma_s`` have shape ``(bands,)``.

    Modes (``crystal`` names a preset of :mod:`birefjax.materials`):

    - ``"crystal"``: the crystal's own Sellmeier indices at each band,
      $n_o(\lambda_k), \Delta n(\lambda_k)$ =
      ``birefjax.materials.birefringence(crystal, λ_k)`` (``medium.n_o``,
      ``medium.delta_n`` are not used).
    - ``"shape"``: the medium's indices hold at ``reference_nm`` and borrow
      the crystal's dispersion shape,
      $n_o(\lambda) = n_o + [n_{o,c}(\lambda) - n_{o,c}(\lambda_{ref})]$,
      $\Delta n(\lambda) = \Delta n\,\Delta n_c(\lambda)/\Delta n_c(\lambda_{ref})$
      (so the seed's n_o = 1.61, Δn = 0.03 are kept at λ_ref).
    - ``"none"``: the same indices in every band (``crystal`` ignored).

    σa, σs must be scalars, one value, or one per band (broadcast). The
    wavelengths are checked against the crystal's fitted range (InputError).
    Dtype follows ``medium``; differentiable in the medium's values.
    """
    import jax

    from ..medium import Medium

    wl = np.asarray(wavelengths_nm, dtype=float).reshape(-1)
    B = wl.size
    if mode not in DISPERSION_MODES:
        raise ValueError(f"dispersion mode must be one of {DISPERSION_MODES}, got {mode!r}")
    if mode != "none" and not crystal:
        raise ValueError(f"dispersion mode {mode!r} needs a crystal name")
    dtype = medium.sigma_a.dtype

    def per_band(v, name):
        v = jnp.asarray(v)
        if v.size not in (1, B):
            raise ValueError(f"{name} has {v.size} values but there are {B} bands")
        return jnp.broadcast_to(v.reshape(-1), (B,))

    if mode == "none":
        n_o = per_band(medium.n_o, "n_o")
        delta_n = per_band(medium.delta_n, "delta_n")
    else:
        # Crystal curves are constants (host values even under jit).
        with jax.ensure_compile_time_eval():
            n_c, dn_c = (np.asarray(v, dtype=float) for v in birefringence(crystal, wl))
            if mode == "shape":
                n_ref, dn_ref = (float(v) for v in birefringence(crystal, float(reference_nm)))
        if mode == "crystal":
            n_o = jnp.asarray(n_c, dtype)
            delta_n = jnp.asarray(dn_c, dtype)
        else:
            if dn_ref == 0:
                raise ValueError(f"{crystal} has Δn = 0 at {reference_nm} nm: no dispersion shape for Δn")
            n_o = jnp.reshape(medium.n_o, ()) + jnp.asarray(n_c - n_ref, dtype)
            delta_n = jnp.reshape(medium.delta_n, ()) * jnp.asarray(dn_c / dn_ref, dtype)
    return Medium(
        sigma_a=per_band(medium.sigma_a, "sigma_a"),
        sigma_s=per_band(medium.sigma_s, "sigma_s"),
        g=medium.g,
        n_o=n_o,
        delta_n=delta_n,
        optic_axis=medium.optic_axis,
        n_outside=medium.n_outside,
    )
