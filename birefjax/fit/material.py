"""The fitted material as TOML: a ``[medium]`` table (:class:`birefjax.scene.MediumConfig`
keys, so a render config can include it as it is) and a ``[fit]`` table with the
fit's verdict as keys (``success``, ``message``, ``adequate``, ``reduced_chi2``,
``model``, ``experiment``: what ``birefjax export`` reads to warn), under comment
lines that say how well the fit went and what its errors are.

σs is written from the fitted σs′ with the stated HG g: σs = σs′/(1 − g)
(the definition σs′ = σs (1 − g), Jensen et al. 2001 §2).
"""

import tomli_w


def _bands(v) -> list:
    """A scalar or a per-band sequence as a list of floats."""
    import numpy as np

    return [float(x) for x in np.atleast_1d(np.asarray(v, np.float64))]


def medium_table(*, sigma_a, sigma_s_prime, g, n_o, delta_n, optic_axis, n_outside) -> dict:
    """A ``[medium]`` table (floats; σa and σs as lists: one band, or one per
    band when ``sigma_a``, ``sigma_s_prime`` are sequences) from fitted values."""
    g = float(g)
    return {
        "sigma_a": _bands(sigma_a),
        "sigma_s": [s / (1.0 - g) for s in _bands(sigma_s_prime)],
        "g": g,
        "n_o": float(n_o),
        "delta_n": float(delta_n),
        "optic_axis": [float(v) for v in optic_axis],
        "n_outside": float(n_outside),
    }


def verdict_table(fit, *, experiment: str, model: str) -> dict:
    """The ``[fit]`` table: the fit's verdict as TOML keys. ``adequate`` is
    left out when the fit has no goodness-of-fit test (no σ: "unknown")."""
    why = getattr(fit, "why_not", None) if not fit.success else None  # FitResult.why_not; a bare verdict may lack it
    table = {"experiment": str(experiment), "model": str(model), "success": bool(fit.success),
             "message": str(why or fit.message)}
    if fit.adequate is not None:
        table["adequate"] = bool(fit.adequate)
        if fit.adequate is False and fit.adequacy_note:
            table["adequacy_note"] = " ".join(str(fit.adequacy_note).split())
    table["reduced_chi2"] = float(fit.reduced_chi2)
    return table


def fitted_medium_toml(medium: dict, fit, *, experiment: str, model: str, notes=()) -> str:
    """The text of ``fitted_medium.toml``: a header naming the experiment, the
    fit's success, χ²_red, goodness of fit (``adequate``) and model, a
    ``# WARNING:`` line when the model does not describe the data
    (:attr:`~birefjax.fit.FitResult.adequacy_note`), one
    ``# name = value +- stderr`` line per free parameter and any ``notes``
    lines (warnings), then ``[fit]`` (:func:`verdict_table`) and ``[medium]``."""
    why = getattr(fit, "why_not", None) if not fit.success else None
    header = (f"# fitted by birefjax {experiment}: success={fit.success} ({why or fit.message}); "
              f"chi2_red={fit.reduced_chi2:.4g}; adequate={fit.adequate}; model={model}\n"
              + (f"# WARNING: {fit.adequacy_note}\n" if fit.adequate is False else "")
              + "".join(f"# {k} = {fit.params[k]:.6g} +- {fit.stderr[k]:.3g}\n" for k in fit.free)
              + "".join(f"# {' '.join(str(n).splitlines())}\n" for n in notes))
    return header + tomli_w.dumps({"fit": verdict_table(fit, experiment=experiment, model=model), "medium": medium})
