r"""Does the model describe the data? The χ² goodness-of-fit test.

With absolute weights (σ given) and a model that describes the data, the
minimised χ² follows a χ² distribution with ν = n − p degrees of freedom
(linearised, Gaussian errors; Press et al., *Numerical Recipes* §15.1-15.2).
Its survival probability

$$p = Q(\nu/2,\ \chi^2/2) = \frac{\Gamma(\nu/2,\ \chi^2/2)}{\Gamma(\nu/2)}$$

(the regularised upper incomplete gamma function, ``jax.scipy.special.gammaincc``)
is the chance of a χ² at least this large. ``p`` < :data:`ADEQUACY_P_VALUE`
marks the fit *inadequate*: the model does not describe the data, and the
standard errors (curvature of χ² at its minimum) are not the parameters'
uncertainty: a fitted value can be many standard errors from the truth
(issue 14: the dipole on a transport profile, σa ±0.3 % while 40 % off). Without
σ (relative weights, χ² scale estimated from the scatter) there is no test:
``None``.
"""

import numpy as np

# Threshold of the χ² survival probability below which a fit is inadequate.
ADEQUACY_P_VALUE = 1e-3
# Models for which the suggestion to use the tabulated transport model is moot.
TABULATED_MODELS = ("mc_table", "mc_table_total")


def chi2_p_value(chi2, dof):
    """χ² survival probability Q(ν/2, χ²/2) (numpy float64 array, the shape of
    the broadcast inputs); NaN where ν ≤ 0 or χ² is not finite."""
    import jax.numpy as jnp  # here, not at import: birefjax.fit loads without JAX
    from jax.scipy.special import gammaincc

    c = np.asarray(chi2, np.float64)
    d = np.asarray(dof, np.float64)
    c, d = np.broadcast_arrays(c, d)
    ok = (d > 0) & np.isfinite(c)
    q = gammaincc(jnp.asarray(np.where(ok, d, 1.0) / 2), jnp.asarray(np.where(ok, np.maximum(c, 0.0), 0.0) / 2))
    return np.where(ok, np.asarray(q, np.float64), np.nan)


def adequacy(chi2, dof, relative: bool):
    """(p-value, adequate) of a fit or a batch of fits.

    ``relative``: the weights were relative (no σ) → ``(None, None)``.
    Otherwise ``adequate`` is ``p ≥ ADEQUACY_P_VALUE``, False for a non-finite
    χ², and ``None`` where ν ≤ 0 (nothing to test). Scalars in → Python
    scalars out; arrays in → numpy arrays (``adequate`` an object array only
    when some lane has ν ≤ 0).
    """
    if relative:
        return None, None
    p = chi2_p_value(chi2, dof)
    c = np.broadcast_to(np.asarray(chi2, np.float64), p.shape)
    d = np.broadcast_to(np.asarray(dof, np.float64), p.shape)
    ok = np.where(np.isfinite(c), p >= ADEQUACY_P_VALUE, False)
    if p.ndim == 0:
        return float(p), (None if d <= 0 else bool(ok))
    if np.any(d <= 0):
        out = ok.astype(object)
        out[d <= 0] = None
        return p, out
    return p, ok


def adequacy_note(model_name: str, reduced_chi2: float, dof: int, p_value: float) -> str:
    """The one line that reports say when a fit is inadequate."""
    text = (f"the model {model_name!r} does not describe the data (chi2_red = {reduced_chi2:.4g} for {int(dof)} "
            f"degrees of freedom, p = {p_value:.2g} < {ADEQUACY_P_VALUE:g}): its standard errors are not the "
            "parameters' uncertainty")
    if model_name in TABULATED_MODELS:
        return text + "; check sigma, the fixed g and eta, the radii and the data's units (mm, mm^-2 per entering power)"
    return text + '; try the transport-exact tabulated model (model = "mc_table_total")'


__all__ = ["ADEQUACY_P_VALUE", "chi2_p_value", "adequacy", "adequacy_note"]
