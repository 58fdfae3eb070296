"""Forward-model adapter: anything ``f(params: dict, x) → prediction`` can be fitted.

A :class:`ForwardModel` names its parameters, gives defaults for those a user
may leave out, and optionally a closed-form start ``initial(x, y, fixed)``.
The fitting code never looks inside: the scattering engineer's profiles
(``birefjax.scatter``), the beam-spot map of the renderer, or a test model all
plug in the same way. Models are evaluated for **one** data set (x of shape
``(n,)`` or any pytree); batches are vmapped outside.

Registered by name (built on first use):

- any name in the profile registry ``birefjax.scatter.profile(name)``
  (``"dipole"``, Jensen et al. 2001; ``"better_dipole"``, d'Eon 2012;
  ``"pbd"``, photon beam diffusion, multiple scattering; and whatever
  :func:`birefjax.scatter.register_profile` adds): R(r) in mm⁻², parameters
  (σa, σs′, η), η = 1.3 by default; the profile gets ``g=p.get("g", 0.0)``
  (diffusion ignores it).
- ``"pbd_total"``: photon beam diffusion multiple + single scattering
  (``birefjax.scatter.pbd_profile``), parameters (σa, σs′, g, η).
- ``"mc_table"`` / ``"mc_table_total"``: the transport-exact Monte Carlo
  tables (``birefjax.scatter.tabulated_profile``, multiple / single +
  multiple), parameters (σa, σs′, g, η), g and η bounded to the table grid,
  the tables' own noise added to σ (``relative_noise``).
- ``"birefringent_<profile>"``: the uniaxial radial profile
  (``birefjax.scatter.birefringent_profile``), parameters (σa, σs′, n_o, Δn,
  axis_theta, axis_phi).
- your own: :func:`register_model`.
"""

import dataclasses
import functools
from collections.abc import Callable

import jax.numpy as jnp

from birefjax.errors import InputError


@dataclasses.dataclass(frozen=True, eq=False)
class ForwardModel:
    """A forward model for fitting (hashed by identity: one compile per model).

    **Attributes:**

    - ``fn(params, x) -> y``: prediction for one data set; ``params`` is a
      dict of scalars (mm⁻¹ for coefficients), traced.
    - ``names``: every parameter ``fn`` reads.
    - ``defaults``: values used for parameters neither free nor fixed.
    - ``initial(x, y, fixed) -> dict``: optional jnp-traceable closed-form
      start for the free parameters (vmappable over data sets); ``fixed``
      holds only the fixed parameters.
    - ``name``: for reports.
    - ``bounds``: ``name → (lo, hi)``, the domain of a parameter where the
      model is defined (e.g. a table grid): a free one gets this as its
      bounded transform unless the user gives narrower bounds, a fixed one
      must lie inside it (``InputError`` otherwise).
    - ``relative_noise(params, x) -> (n,)``: optional relative standard error
      of the model's own prediction (a Monte Carlo table's noise); with σ
      given the fit adds ``relative_noise · |y|`` to σ in quadrature.
    - ``specialize(fixed) -> ForwardModel | None``: optional; ``fixed`` the
      fixed parameters whose value is one Python float for every data set.
      The fit calls it once, before compiling, and fits with the model it
      returns (same parameters and results; it may use those values as
      constants, e.g. the table model skips corner tables of zero weight).
    """

    fn: Callable
    names: tuple[str, ...]
    defaults: dict = dataclasses.field(default_factory=dict)
    initial: Callable | None = None
    name: str = "custom"
    bounds: dict = dataclasses.field(default_factory=dict)
    relative_noise: Callable | None = None
    specialize: Callable | None = None

    def __call__(self, params, x):
        return self.fn(params, x)


def specialized(model: ForwardModel, fixed: dict) -> ForwardModel:
    """``model.specialize`` applied to the fixed values that are one number
    for every data set (concrete scalars or uniform arrays); ``model``
    itself when it has no hook or the hook returns None."""
    import numpy as np

    if model.specialize is None:
        return model
    uniform = {}
    for k, v in fixed.items():
        try:
            a = np.asarray(v, np.float64)
        except Exception:  # a traced value: not a constant
            continue
        if a.size and np.all(a == a.ravel()[0]):
            uniform[k] = float(a.ravel()[0])
    return model.specialize(uniform) or model


_REGISTRY: dict[str, ForwardModel] = {}

# η of Jensen et al. 2001's measured table (all materials use 1.3).
DEFAULT_ETA = 1.3


def register_model(name: str, model: ForwardModel) -> ForwardModel:
    """Make ``model`` available as ``fit_profile(..., model=name)``."""
    _REGISTRY[name] = model
    return model


def trapezoid_total(r, R):
    """Total reflectance ∫ R(r) 2πr dr over the sampled range (trapezoid rule),
    plus the untouched disc [0, r₀] at R(r₀). A lower estimate when the data
    stop before the tail has decayed."""
    f = 2 * jnp.pi * r * R
    inner = jnp.pi * r[0] ** 2 * R[0]
    return inner + jnp.sum(0.5 * (f[1:] + f[:-1]) * (r[1:] - r[:-1]))


def tail_sigma_tr(r, R):
    """Effective attenuation σtr (mm⁻¹) from the far tail of a radial profile.

    For r ≫ z_v the dipole decays as R ∝ σtr e^{−σtr r}/r² (Farrell et al.
    1992), so the slope of log(r² R) against r over the outer half of the
    points estimates −σtr. Points with R ≤ 0 get no weight.
    """
    n = r.shape[0]
    w = jnp.where((jnp.arange(n) >= n // 2) & (R > 0), 1.0, 0.0).astype(r.dtype)
    yv = jnp.log(jnp.where(R > 0, R, 1.0) * r**2 + jnp.finfo(r.dtype).tiny)
    sw = jnp.maximum(jnp.sum(w), 1.0)
    rm = jnp.sum(w * r) / sw
    ym = jnp.sum(w * yv) / sw
    cov = jnp.sum(w * (r - rm) * (yv - ym))
    var = jnp.maximum(jnp.sum(w * (r - rm) ** 2), jnp.finfo(r.dtype).tiny)
    slope = cov / var
    return jnp.maximum(-slope, 1e-3 / jnp.maximum(r[-1], jnp.finfo(r.dtype).tiny))


def diffusion_start(r, R, eta, coefficients_from_total):
    """Closed-form start for (σa, σs′) from a measured profile.

    Jensen & Buhler 2002 reparameterisation (``birefjax.scatter.coefficients_from_total``,
    as pbrt derives coefficients from a diffuse colour): the total
    R_d = ∫R 2πr dr (:func:`trapezoid_total`, clipped to [1e-4, 0.999]) and the
    diffuse mean free path ℓd = 1/σtr from the tail (:func:`tail_sigma_tr`).
    """
    total = jnp.clip(trapezoid_total(r, R), 1e-4, 0.999)
    sa, ssp = coefficients_from_total(total, 1.0 / tail_sigma_tr(r, R), eta)
    return {"sigma_a": sa, "sigma_s_prime": ssp}


def _scatter_profile_model(name: str) -> ForwardModel:
    """A registered profile (:func:`birefjax.scatter.profile`) as a model of
    (σa, σs′, η). The medium's g reaches the profile as ``p["g"]`` when a
    model lists it (0 otherwise; diffusion profiles ignore it, a
    transport-exact profile registers its own model with g as a parameter)."""
    from birefjax import scatter

    try:
        prof = scatter.profile(name)
    except InputError:
        raise InputError(f"unknown model {name!r}; registered models: {sorted(set(_REGISTRY) | set(MC_TABLE_MODELS))}, profiles: {list(scatter.profile_names())}", key="model") from None

    def fn(p, r):
        return prof(r, p["sigma_a"], p["sigma_s_prime"], p["eta"], g=p.get("g", 0.0))

    def initial(r, R, fixed):
        return diffusion_start(r, R, fixed["eta"], scatter.coefficients_from_total)

    return ForwardModel(fn, ("sigma_a", "sigma_s_prime", "eta"), {"eta": DEFAULT_ETA}, initial, name=name)


def _pbd_total_model() -> ForwardModel:
    """Photon beam diffusion, multiple + single scattering (pbrt-v3's choice),
    ``birefjax.scatter.pbd_profile(r, sigma_a, sigma_s, g, eta)`` with
    σs = σs′/(1 − g); parameters (σa, σs′, g, η), g and η fixed by default."""
    from birefjax import scatter

    def fn(p, r):
        g = p["g"]
        return scatter.pbd_profile(r, p["sigma_a"], p["sigma_s_prime"] / (1 - g), g, p["eta"])

    def initial(r, R, fixed):
        return diffusion_start(r, R, fixed["eta"], scatter.coefficients_from_total)

    return ForwardModel(fn, ("sigma_a", "sigma_s_prime", "g", "eta"), {"eta": DEFAULT_ETA, "g": 0.0}, initial, name="pbd_total")


def _birefringent_model(profile_name: str = "dipole") -> ForwardModel:
    """Radial profile of a uniaxial medium (``birefjax.scatter.birefringent_profile``,
    the package's one boundary model, ``scatter.boundary_modes``), surface
    normal +z, optic axis at polar angle ``axis_theta`` and azimuth
    ``axis_phi`` (radians) from the normal. Parameters (σa, σs′, n_o, Δn,
    axis_theta, axis_phi, g); all but σa, σs′ fixed by default (n_o = 1.3,
    Δn = 0, axis along the normal, g = 0)."""
    from birefjax import scatter
    from birefjax.optics.frame import optic_axis_from_angles

    def fn(p, r):
        th, ph = p["axis_theta"], p["axis_phi"]
        axis = optic_axis_from_angles(th, ph)
        normal = jnp.zeros_like(axis).at[2].set(1.0)
        return scatter.birefringent_profile(r, p["sigma_a"], p["sigma_s_prime"], p["n_o"], p["delta_n"], axis, normal,
                                            profile_name=profile_name, g=p.get("g", 0.0))

    def initial(r, R, fixed):
        return diffusion_start(r, R, fixed["n_o"], scatter.coefficients_from_total)

    return ForwardModel(fn, ("sigma_a", "sigma_s_prime", "n_o", "delta_n", "axis_theta", "axis_phi"),
                        {"n_o": DEFAULT_ETA, "delta_n": 0.0, "axis_theta": 0.0, "axis_phi": 0.0}, initial,
                        name=f"birefringent_{profile_name}")


def get_model(model) -> ForwardModel:
    """A :class:`ForwardModel` from a name or a ForwardModel (returned as is)."""
    if isinstance(model, ForwardModel):
        return model
    if not isinstance(model, str):
        raise InputError(f"model must be a name or a ForwardModel, got {type(model).__name__}", key="model")
    if model not in _REGISTRY:
        if model in MC_TABLE_MODELS:
            _REGISTRY[model] = _mc_table_model(MC_TABLE_MODELS[model], model)
        elif model == "pbd_total":
            _REGISTRY[model] = _pbd_total_model()
        elif model.startswith("birefringent_"):
            _REGISTRY[model] = _birefringent_model(model.removeprefix("birefringent_"))
        else:
            _REGISTRY[model] = _scatter_profile_model(model)
    return _REGISTRY[model]


# ---------------------------------------------------------------- tabulated Monte Carlo (issue 14)
MC_TABLE_MODELS = {"mc_table": "multiple", "mc_table_total": "total"}


def _mc_table_model(part: str, name: str) -> ForwardModel:
    """Transport-exact profile from the shipped Monte Carlo tables
    (``birefjax.scatter.tabulated_profile``, Kienle & Patterson 1996 scaled
    Monte Carlo), parameters (σa, σs′, g, η); g (default 0) and η (default
    1.3) are fixed by default. Fixed g and η must lie on the table grid; a
    freed one is bounded to the grid by its transform (tanh on
    [grid min, grid max], narrower user bounds allowed) and starts at the
    grid's middle. ``part``: ``"multiple"`` (``"mc_table"``) or ``"total"``
    (``"mc_table_total"``, single + multiple: what a measurement sees).

    Start (``initial``): :func:`birefjax.scatter.coefficients_from_total_tabulated`
    on the data's trapezoid total and tail σtr. Model noise
    (``relative_noise``): :func:`birefjax.scatter.tabulated_profile_noise`,
    ≈ 1 % per annulus near the peak for the shipped tables. ``specialize``:
    a g or η fixed to one value for every data set becomes a constant of
    the profile, which then evaluates only the corner tables of nonzero
    weight (one on a grid node)."""
    from birefjax.scatter import (
        coefficients_from_total_tabulated,
        load_grid,
        tabulated_profile,
        tabulated_profile_noise,
    )

    grid = load_grid()
    gs = [float(v) for v, ok in zip(grid.g_values, grid.present.any(axis=1), strict=True) if ok]
    es = [float(v) for v, ok in zip(grid.eta_values, grid.present.any(axis=0), strict=True) if ok]
    bounds = {"g": (gs[0], gs[-1]), "eta": (es[0], es[-1])}
    middle = {k: 0.5 * (lo + hi) for k, (lo, hi) in bounds.items()}

    def fn(p, r):
        return tabulated_profile(r, p["sigma_a"], p["sigma_s_prime"], p["eta"], g=p["g"], part=part)

    def specialize(fixed):
        # fixed g and η as constants: tabulated_profile then evaluates only the
        # corner tables of nonzero weight (1 on a grid node instead of 4)
        consts = {k: fixed[k] for k in ("g", "eta") if k in fixed}
        return _mc_table_specialized(name, tuple(sorted(consts.items()))) if consts else None

    def relative_noise(p, r):
        return tabulated_profile_noise(r, p["sigma_a"], p["sigma_s_prime"], p["eta"], g=p["g"], part=part)

    def initial(r, R, fixed):
        eta = fixed["eta"] if "eta" in fixed else jnp.asarray(middle["eta"], R.dtype)
        g = fixed["g"] if "g" in fixed else jnp.asarray(middle["g"], R.dtype)
        total = jnp.maximum(trapezoid_total(r, R), 1e-4)
        sa, ssp = coefficients_from_total_tabulated(total, 1.0 / tail_sigma_tr(r, R), eta, g=g, part=part)
        return {"sigma_a": sa, "sigma_s_prime": ssp, "g": g, "eta": eta}

    return ForwardModel(fn, ("sigma_a", "sigma_s_prime", "g", "eta"), {"eta": DEFAULT_ETA, "g": 0.0}, initial,
                        name=name, bounds=bounds, relative_noise=relative_noise, specialize=specialize)


@functools.lru_cache(maxsize=32)
def _mc_table_specialized(name: str, consts: tuple) -> ForwardModel:
    """The table model ``name`` with the fixed (g, η) of ``consts`` used as
    constants in its profile (cached: one compile per value set)."""
    from birefjax.scatter import tabulated_profile

    base = get_model(name)
    c = dict(consts)
    part = MC_TABLE_MODELS[name]

    def fn(p, r):
        return tabulated_profile(r, p["sigma_a"], p["sigma_s_prime"], c.get("eta", p["eta"]), g=c.get("g", p["g"]),
                                 part=part)

    return dataclasses.replace(base, fn=fn, specialize=None)
