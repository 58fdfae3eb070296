"""Kernel cases of the extremes study: what is evaluated, on which grid.

A :class:`Case` is one public library kernel wrapped as a single-sample
function ``fn(inputs: dict) -> pytree`` plus a grid of numpy (float64)
inputs and, per grid point, the extreme-axis labels it sits on
(e.g. ``{"delta_n": "-1e-07", "incidence_deg": "89.99"}``). The harness
vmaps ``fn``, takes ``jax.grad`` of the sum of its finite-by-contract
outputs w.r.t. the continuous inputs named in ``diff``, and counts
non-finite values in both.

Every kernel is the library's own (never re-implemented here).
"""

import dataclasses
import itertools
import math
from collections.abc import Callable

import numpy as np

__all__ = ["Axes", "Case", "all_cases", "axis_vector", "incident_direction", "product_grid"]


@dataclasses.dataclass(frozen=True)
class Axes:
    """The extreme values of every axis (from the config)."""

    delta_n: tuple[float, ...]
    incidence_deg: tuple[float, ...]
    axis: tuple[str, ...]
    albedo: tuple[float, ...]
    sigma_t: tuple[float, ...]
    r: tuple[float, ...]
    g: tuple[float, ...]
    n_o: float = 1.5


@dataclasses.dataclass
class Case:
    name: str
    group: str
    fn: Callable
    inputs: dict  # name -> float64 numpy array with leading grid axis
    labels: list  # per grid point: {axis: level-string}
    diff: tuple  # input names to differentiate
    # Outputs allowed to be non-finite by contract, as a function
    # (outputs pytree) -> pytree of bool "must be finite" masks (None = all).
    finite_mask: Callable | None = None
    note: str = ""


def _lab(x) -> str:
    return f"{x:g}" if isinstance(x, float | int) else str(x)


def product_grid(**levels):
    """Cartesian product of named level lists → (list of dicts, labels)."""
    names = list(levels)
    pts = [dict(zip(names, combo, strict=True)) for combo in itertools.product(*(levels[n] for n in names))]
    labels = [{k: _lab(v) for k, v in p.items()} for p in pts]
    return pts, labels


def incident_direction(theta_deg):
    """Unit incident direction in the x–z plane travelling down (−z)."""
    t = math.radians(theta_deg)
    return np.array([math.sin(t), 0.0, -math.cos(t)])


def axis_vector(kind: str, theta_deg: float, n_o: float):
    """Optic axis for a named orientation relative to an incidence angle.

    ``ray``: along the refracted ordinary ray (axis ∥ wave normal, the
    degenerate direction); ``ray_perp``: ⟂ that ray within the plane of
    incidence; ``normal``: along the surface normal; ``in_plane``: in the
    surface, in the plane of incidence; ``perp``: in the surface, ⟂ the
    plane of incidence; ``oblique``: (1, 1, 1)/√3.
    """
    t = math.radians(theta_deg)
    st = math.sin(t) / n_o
    ct = math.sqrt(1 - st * st)
    ray = np.array([st, 0.0, -ct])
    vec = {
        "ray": ray,
        "ray_perp": np.array([ct, 0.0, st]),
        "normal": np.array([0.0, 0.0, 1.0]),
        "in_plane": np.array([1.0, 0.0, 0.0]),
        "perp": np.array([0.0, 1.0, 0.0]),
        "oblique": np.ones(3) / math.sqrt(3.0),
    }[kind]
    return vec / np.linalg.norm(vec)


def _stack(pts, keys_fns):
    return {k: np.asarray([f(p) for p in pts], dtype=np.float64) for k, f in keys_fns.items()}


def _sum_floats(tree):
    import jax
    import jax.numpy as jnp

    leaves = [x for x in jax.tree_util.tree_leaves(tree) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.inexact)]
    return sum(jnp.sum(x) for x in leaves)


# ---------------------------------------------------------------- optics


def optics_cases(ax: Axes) -> list[Case]:
    from .. import optics as O

    n_o = ax.n_o
    pts, labels = product_grid(delta_n=list(ax.delta_n), incidence_deg=list(ax.incidence_deg), axis=list(ax.axis))
    inp = _stack(pts, {
        "d": lambda p: incident_direction(p["incidence_deg"]),
        "optic_axis": lambda p: axis_vector(p["axis"], p["incidence_deg"], n_o),
        "n_o": lambda p: n_o,
        "delta_n": lambda p: p["delta_n"],
    })
    # Internal rays leaving through the top face (outward normal +z) at the
    # same angles (beyond the critical angle: TIR, masked by contract).
    inp_exit = dict(inp)
    inp_exit["ray"] = inp["d"] * np.array([1.0, 1.0, -1.0])
    normal_in = np.array([0.0, 0.0, -1.0])
    normal_out = -normal_in
    diff = ("d", "optic_axis", "n_o", "delta_n")
    cases = []

    def add(name, fn, inputs=inp, d=diff, mask=None):
        cases.append(Case(name, "optics", fn, inputs, labels, d, mask))

    def nin(x):
        return np.asarray(normal_in, x.dtype)

    def nout(x):
        return np.asarray(normal_out, x.dtype)

    def one(x):
        return np.asarray(1.0, x.dtype)

    add("optics.refract_ordinary", lambda p: O.refract_ordinary(p["d"], nin(p["d"]), one(p["d"]), p["n_o"]), d=("d", "n_o"))
    add("optics.refract_extraordinary", lambda p: O.refract_extraordinary(p["d"], nin(p["d"]), p["optic_axis"], one(p["d"]), p["n_o"], delta_n=p["delta_n"]))
    add("optics.fresnel_split[exact]", lambda p: O.fresnel_split(p["d"], nin(p["d"]), p["optic_axis"], one(p["d"]), p["n_o"], delta_n=p["delta_n"]))
    add("optics.fresnel_split[projected]", lambda p: O.fresnel_split(p["d"], nin(p["d"]), p["optic_axis"], one(p["d"]), p["n_o"], delta_n=p["delta_n"], method="projected"))
    add("optics.fresnel_dielectric", lambda p: O.fresnel_dielectric(-p["d"][2], one(p["d"]), p["n_o"]), d=("d", "n_o"))
    add("optics.fresnel_dielectric[inside]", lambda p: O.fresnel_dielectric(-p["d"][2], p["n_o"], one(p["d"])), d=("d", "n_o"))
    add("optics.exit_ordinary", lambda p: O.exit_ordinary(p["ray"], nout(p["ray"]), p["n_o"], one(p["ray"])), inputs=inp_exit, d=("ray", "n_o"))
    add("optics.exit_extraordinary", lambda p: O.exit_extraordinary(p["ray"], nout(p["ray"]), p["optic_axis"], p["n_o"], None, one(p["ray"]), delta_n=p["delta_n"]), inputs=inp_exit, d=("ray", "optic_axis", "n_o", "delta_n"))
    for mode in ("o", "e"):
        add(f"optics.fresnel_exit[{mode}]", lambda p, mode=mode: O.fresnel_exit(p["ray"], nout(p["ray"]), p["optic_axis"], p["n_o"], None, one(p["ray"]), mode, delta_n=p["delta_n"]), inputs=inp_exit, d=("ray", "optic_axis", "n_o", "delta_n"))
    for mi, mo in (("o", "o"), ("o", "e"), ("e", "o"), ("e", "e")):
        add(f"optics.reflect_internal[{mi}->{mo}]", lambda p, mi=mi, mo=mo: O.reflect_internal(p["ray"], nout(p["ray"]), p["optic_axis"], p["n_o"], mode_in=mi, mode_out=mo, delta_n=p["delta_n"]), inputs=inp_exit, d=("ray", "optic_axis", "n_o", "delta_n"))
    add("optics.ray_index", lambda p: O.ray_index(-p["ray"], p["optic_axis"], p["n_o"], delta_n=p["delta_n"]), inputs=inp_exit, d=("ray", "optic_axis", "n_o", "delta_n"))
    add("optics.wave_from_ray", lambda p: O.wave_from_ray(-p["ray"], p["optic_axis"], p["n_o"], delta_n=p["delta_n"]), inputs=inp_exit, d=("ray", "optic_axis", "n_o", "delta_n"))
    for mode in ("o", "e"):
        add(f"optics.internal_ray_towards[{mode}]", lambda p, mode=mode: O.internal_ray_towards(p["ray"], nout(p["ray"]), p["optic_axis"], one(p["ray"]), p["n_o"], mode=mode, delta_n=p["delta_n"]), inputs=inp_exit, d=("ray", "optic_axis", "n_o", "delta_n"))

    # Angle-parametrised helpers: θ between wave normal and axis.
    pts2, labels2 = product_grid(delta_n=list(ax.delta_n), theta_deg=[0.0, 1e-4, 45.0, 89.99, 90.0])
    inp2 = _stack(pts2, {"theta": lambda p: math.radians(p["theta_deg"]), "n_o": lambda p: n_o, "delta_n": lambda p: p["delta_n"]})
    for nm in ("walkoff_angle", "extraordinary_index"):
        f = getattr(O, nm)
        cases.append(Case(f"optics.{nm}", "optics", lambda p, f=f: f(p["theta"], p["n_o"], delta_n=p["delta_n"]), inp2, labels2, ("theta", "n_o", "delta_n")))
    return cases


# ---------------------------------------------------------------- scatter


def _medium_grid(ax: Axes, with_r: bool):
    levels = dict(sigma_t=list(ax.sigma_t), albedo=list(ax.albedo))
    if with_r:
        levels["r"] = list(ax.r)
    levels["eta"] = [1.0, ax.n_o]
    return product_grid(**levels)


def scatter_cases(ax: Axes) -> list[Case]:
    from .. import scatter as S

    cases = []
    # Henyey–Greenstein phase and sampling.
    cos_lv = [-1.0, -0.999999, 0.0, 0.999999, 1.0]
    pts, labels = product_grid(g=list(ax.g), cos_theta=cos_lv)
    inp = _stack(pts, {"g": lambda p: p["g"], "cos_theta": lambda p: p["cos_theta"]})
    cases.append(Case("scatter.hg_phase", "scatter", lambda p: S.hg_phase(p["cos_theta"], p["g"]), inp, labels, ("cos_theta", "g")))
    u_lv = [0.0, 1e-7, 0.5, 1 - 1e-7, 1.0]
    pts, labels = product_grid(g=list(ax.g), u=u_lv)
    inp = _stack(pts, {"g": lambda p: p["g"], "u": lambda p: p["u"], "u2": lambda p: 0.3,
                       "w_in": lambda p: np.array([0.0, 0.6, -0.8])})
    cases.append(Case("scatter.sample_hg_cos", "scatter", lambda p: S.sample_hg_cos(p["u"], p["g"]), inp, labels, ("u", "g")))
    cases.append(Case("scatter.sample_hg_direction", "scatter", lambda p: S.sample_hg_direction(p["u"], p["u2"], p["w_in"], p["g"]), inp, labels, ("u", "u2", "w_in", "g")))
    pts, labels = product_grid(g=list(ax.g), cos_theta=cos_lv)
    inp = _stack(pts, {"g": lambda p: p["g"], "w_in": lambda p: np.array([0.0, 0.0, 1.0]),
                       "w_out": lambda p: np.array([math.sqrt(max(0.0, 1 - p["cos_theta"] ** 2)), 0.0, p["cos_theta"]])})
    cases.append(Case("scatter.hg_pdf_direction", "scatter", lambda p: S.hg_pdf_direction(p["w_in"], p["w_out"], p["g"]), inp, labels, ("w_in", "w_out", "g")))

    # Diffusion: scalars of η.
    eta_lv = [1.0 / 1.6, 1.0, 1.0 + 1e-7, 1.3, 2.5]
    pts, labels = product_grid(eta=eta_lv)
    inp = _stack(pts, {"eta": lambda p: p["eta"]})
    cases.append(Case("scatter.fdr", "scatter", lambda p: S.fdr(p["eta"]), inp, labels, ("eta",)))
    cases.append(Case("scatter.A_coefficient", "scatter", lambda p: S.A_coefficient(p["eta"]), inp, labels, ("eta",)))
    pts, labels = product_grid(albedo=list(ax.albedo), eta=eta_lv)
    inp = _stack(pts, {"albedo": lambda p: p["albedo"], "eta": lambda p: p["eta"]})
    cases.append(Case("scatter.dipole_total", "scatter", lambda p: S.dipole_total(p["albedo"], p["eta"]), inp, labels, ("albedo", "eta")))
    cases.append(Case("scatter.albedo_from_total", "scatter", lambda p: S.albedo_from_total(0.9 * p["albedo"], p["eta"]), inp, labels, ("albedo", "eta")))

    # Profiles and coefficient helpers on σt × albedo′ (× r) × η.
    def coeffs(p):
        return {"sigma_a": (1 - p["albedo"]) * p["sigma_t"], "sigma_s_prime": p["albedo"] * p["sigma_t"]}

    pts, labels = _medium_grid(ax, with_r=False)
    inp = _stack(pts, {"sigma_a": lambda p: coeffs(p)["sigma_a"], "sigma_s_prime": lambda p: coeffs(p)["sigma_s_prime"], "eta": lambda p: p["eta"]})
    dd = ("sigma_a", "sigma_s_prime")
    cases.append(Case("scatter.sigma_tr", "scatter", lambda p: S.sigma_tr(p["sigma_a"], p["sigma_s_prime"]), inp, labels, dd))
    cases.append(Case("scatter.z_r", "scatter", lambda p: S.z_r(p["sigma_a"], p["sigma_s_prime"]), inp, labels, dd))
    cases.append(Case("scatter.z_v", "scatter", lambda p: S.z_v(p["sigma_a"], p["sigma_s_prime"], p["eta"]), inp, labels, dd + ("eta",)))
    pts, labels = _medium_grid(ax, with_r=True)
    inp = _stack(pts, {"r": lambda p: p["r"], "sigma_a": lambda p: coeffs(p)["sigma_a"], "sigma_s_prime": lambda p: coeffs(p)["sigma_s_prime"], "eta": lambda p: p["eta"]})
    cases.append(Case("scatter.dipole_profile", "scatter", lambda p: S.dipole_profile(p["r"], p["sigma_a"], p["sigma_s_prime"], p["eta"]), inp, labels, ("r",) + dd + ("eta",)))
    for pname in profile_names():
        if pname == "dipole":
            continue
        fn = S.profile(pname)
        cases.append(Case(f"scatter.profile[{pname}]", "scatter", lambda p, fn=fn: fn(p["r"], p["sigma_a"], p["sigma_s_prime"], p["eta"]), inp, labels, ("r",) + dd + ("eta",)))
    # Single-scattering profile: needs σs and g (σs′ = σs (1 − g)).
    pts, labels_g = product_grid(sigma_t=list(ax.sigma_t), albedo=list(ax.albedo), r=list(ax.r), g=list(ax.g))
    inp_g = _stack(pts, {"r": lambda p: p["r"], "sigma_a": lambda p: (1 - p["albedo"]) * p["sigma_t"],
                         "sigma_s": lambda p: p["albedo"] * p["sigma_t"], "g": lambda p: p["g"], "eta": lambda p: ax.n_o})
    cases.append(Case("scatter.pbd_single_profile", "scatter", lambda p: S.pbd_single_profile(p["r"], p["sigma_a"], p["sigma_s"], p["g"], p["eta"], n_samples=16),
                      inp_g, labels_g, ("r", "sigma_a", "sigma_s", "g", "eta")))
    pts, labels_t = _medium_grid(ax, with_r=False)
    inp_t = _stack(pts, {"sigma_a": lambda p: coeffs(p)["sigma_a"], "sigma_s_prime": lambda p: coeffs(p)["sigma_s_prime"], "eta": lambda p: p["eta"]})
    for pname in profile_names():
        cases.append(Case(f"scatter.profile_total[{pname}]", "scatter", lambda p, pname=pname: S.profile_total(pname, p["sigma_a"], p["sigma_s_prime"], p["eta"]), inp_t, labels_t, dd + ("eta",)))
    # Diffusion BSSRDF at grazing in/out directions and r extremes.
    pts, labels_b = product_grid(incidence_deg=list(ax.incidence_deg), r=list(ax.r), sigma_t=[ax.sigma_t[0], 1.0, ax.sigma_t[-1]])
    def w(p):
        t = math.radians(p["incidence_deg"])
        return np.array([math.sin(t), 0.0, math.cos(t)])
    inp_b = _stack(pts, {"x_o": lambda p: np.array([p["r"], 0.0, 0.0]), "w": w, "sigma_a": lambda p: 0.1 * p["sigma_t"],
                         "sigma_s_prime": lambda p: 0.9 * p["sigma_t"], "eta": lambda p: ax.n_o})
    for pname in profile_names():
        def bfn(p, pname=pname):
            z = jnp_zeros3(p["x_o"])
            nrm = z.at[2].set(1.0)
            return S.bssrdf(z, p["w"], nrm, p["x_o"], p["w"], nrm, p["sigma_a"], p["sigma_s_prime"], p["eta"], profile_name=pname)
        cases.append(Case(f"scatter.bssrdf[{pname}]", "scatter", bfn, inp_b, labels_b, ("x_o", "w", "sigma_a", "sigma_s_prime", "eta")))
    cases.extend(_single_scattering_cases(ax, S))
    return cases


def _single_scattering_cases(ax: Axes, S) -> list[Case]:
    """Single scattering (isotropic and o/e) and the birefringent diffusion
    profile on Δn × view angle × axis, and on medium extremes."""
    cases = []
    n_o = ax.n_o
    pts, labels = product_grid(delta_n=list(ax.delta_n), incidence_deg=list(ax.incidence_deg), axis=["normal", "in_plane", "perp", "oblique"])

    def view(p):
        t = math.radians(p["incidence_deg"])
        return np.array([math.sin(t), 0.0, math.cos(t)])

    inp = _stack(pts, {"w_o": view, "w_i": lambda p: np.array([-0.6, 0.0, 0.8]),
                       "optic_axis": lambda p: axis_vector(p["axis"], 45.0, n_o), "delta_n": lambda p: p["delta_n"],
                       "n_o": lambda p: n_o, "sigma_a": lambda p: 0.014, "sigma_s": lambda p: 0.7, "g": lambda p: 0.0})

    def ss_b(p, weighting):
        z = jnp_zeros3(p["w_o"])
        nrm = z.at[2].set(1.0)
        return S.single_scattering_birefringent(z, p["w_o"], nrm, p["w_i"], p["sigma_a"], p["sigma_s"], p["g"], p["n_o"], p["delta_n"], p["optic_axis"],
                                                n_samples=8, weighting=weighting)

    d = ("w_o", "w_i", "optic_axis", "n_o", "delta_n", "sigma_a", "sigma_s")
    cases.append(Case("scatter.single_scattering_birefringent[fresnel]", "scatter", lambda p: ss_b(p, "fresnel"), inp, labels, d))
    cases.append(Case("scatter.single_scattering_birefringent[seed]", "scatter", lambda p: ss_b(p, "seed"), inp, labels, d))
    # Medium extremes: isotropic single scattering, grazing view.
    pts, labels2 = product_grid(sigma_t=list(ax.sigma_t), albedo=list(ax.albedo), g=list(ax.g), incidence_deg=[0.0, 89.99])
    inp2 = _stack(pts, {"w_o": view, "w_i": lambda p: np.array([-0.6, 0.0, 0.8]), "eta": lambda p: n_o,
                        "sigma_a": lambda p: (1 - p["albedo"]) * p["sigma_t"], "sigma_s": lambda p: p["albedo"] * p["sigma_t"], "g": lambda p: p["g"]})

    def ss(p):
        z = jnp_zeros3(p["w_o"])
        return S.single_scattering(z, p["w_o"], z.at[2].set(1.0), p["w_i"], p["sigma_a"], p["sigma_s"], p["g"], p["eta"], n_samples=8)

    cases.append(Case("scatter.single_scattering", "scatter", ss, inp2, labels2, ("w_o", "w_i", "sigma_a", "sigma_s", "g", "eta")))
    pts, labels3 = product_grid(delta_n=list(ax.delta_n), r=list(ax.r), axis=["normal", "in_plane", "oblique"])
    inp3 = _stack(pts, {"r": lambda p: p["r"], "delta_n": lambda p: p["delta_n"], "optic_axis": lambda p: axis_vector(p["axis"], 45.0, n_o),
                        "n_o": lambda p: n_o, "sigma_a": lambda p: 0.014, "sigma_s_prime": lambda p: 0.7})

    def bp(p):
        nrm = jnp_zeros3(p["r"]).at[2].set(1.0)
        return S.birefringent_profile(p["r"], p["sigma_a"], p["sigma_s_prime"], p["n_o"], p["delta_n"], p["optic_axis"], nrm)

    def bt(p):
        nrm = jnp_zeros3(p["r"]).at[2].set(1.0)
        return S.birefringent_total(p["sigma_a"], p["sigma_s_prime"], p["n_o"], p["delta_n"], p["optic_axis"], nrm)

    dd = ("r", "delta_n", "optic_axis", "n_o", "sigma_a", "sigma_s_prime")
    cases.append(Case("scatter.birefringent_profile", "scatter", bp, inp3, labels3, dd))
    cases.append(Case("scatter.birefringent_total", "scatter", bt, inp3, labels3, dd[1:]))
    return cases


def jnp_zeros3(like):
    import jax.numpy as jnp

    return jnp.zeros(3, jnp.asarray(like).dtype)


def profile_names() -> list[str]:
    """Names in the scattering profile registry (``birefjax.scatter.PROFILE_NAMES``)."""
    from ..scatter import PROFILE_NAMES

    return list(PROFILE_NAMES)


# ---------------------------------------------------------------- render (beam-spot kernels)


def render_cases(ax: Axes) -> list[Case]:
    """The slice kernels (beam entry, single-scattering exitance, maps) on
    Δn × incidence × axis × (σt, albedo, g) extremes."""
    from ..medium import Medium
    from ..render import RenderSettings, slices
    n_o = ax.n_o
    pts, labels = product_grid(delta_n=list(ax.delta_n), incidence_deg=[0.0, 60.0, 89.99], axis=["normal", "in_plane", "ray"])
    base = _stack(pts, {
        "d": lambda p: incident_direction(p["incidence_deg"]),
        "optic_axis": lambda p: axis_vector(p["axis"], p["incidence_deg"], n_o),
        "delta_n": lambda p: p["delta_n"],
        "n_o": lambda p: n_o,
    })
    st = RenderSettings(samples_per_ray=4)

    def med(p, sigma_t=1.0, albedo=0.9, g=0.0):
        one = np.asarray(1.0, p["n_o"].dtype)
        return Medium(sigma_a=(1 - albedo) * sigma_t * one, sigma_s=albedo * sigma_t * one, g=g * one, n_o=p["n_o"], delta_n=p["delta_n"], optic_axis=p["optic_axis"], n_outside=one)

    def maps(p, **kw):
        xs = np.asarray([0.0, 0.5, 3.0], p["n_o"].dtype)
        out = slices.beam_spot_maps(p["d"], med(p, **kw), xs, xs, st)
        return {k: out[k] for k in ("single_o", "single_e", "multiple", "T_o", "T_e", "R_specular")}

    cases = [Case("render.beam_entry", "render", lambda p: slices.beam_entry(p["d"], med(p)), base, labels, ("d", "optic_axis", "n_o", "delta_n")),
             Case("render.beam_spot_maps", "render", maps, base, labels, ("d", "optic_axis", "n_o", "delta_n"))]
    # Medium extremes at a fixed oblique birefringent geometry.
    pts, labels2 = product_grid(sigma_t=list(ax.sigma_t), albedo=list(ax.albedo), g=list(ax.g))
    inp = _stack(pts, {"sigma_t": lambda p: p["sigma_t"], "albedo": lambda p: p["albedo"], "g": lambda p: p["g"],
                       "d": lambda p: incident_direction(45.0), "optic_axis": lambda p: axis_vector("oblique", 45.0, n_o),
                       "delta_n": lambda p: 0.01, "n_o": lambda p: n_o})
    cases.append(Case("render.beam_spot_maps[medium]", "render", lambda p: maps(p, sigma_t=p["sigma_t"], albedo=p["albedo"], g=p["g"]), inp, labels2, ("sigma_t", "albedo", "g", "delta_n")))

    import jax.numpy as jnp

    # The renderer's dipole gather: one query, a sample at distance r and a
    # coincident one (r = 0), on σt × albedo′ × r × η.
    from ..render import gather_dipole

    pts, labels3 = _medium_grid(ax, with_r=True)
    inp = _stack(pts, {"r": lambda p: p["r"], "sigma_a": lambda p: (1 - p["albedo"]) * p["sigma_t"],
                       "sigma_s_prime": lambda p: p["albedo"] * p["sigma_t"], "eta": lambda p: p["eta"]})

    def gd(p):
        z = jnp_zeros3(p["r"])
        q = z[None, :]
        s = jnp.stack([z.at[0].set(p["r"]), z])
        w = jnp.asarray([1.0, 0.5], p["r"].dtype)
        return gather_dipole(q, s, w, p["sigma_a"], p["sigma_s_prime"], jnp.stack([p["eta"], p["eta"]]))

    cases.append(Case("render.gather_dipole", "render", gd, inp, labels3, ("r", "sigma_a", "sigma_s_prime", "eta")))
    return cases


# ---------------------------------------------------------------- geometry


def geometry_cases(ax: Axes) -> list[Case]:
    """Ray casting on a box (a slab face) with grazing rays, rays along edges,
    rays started on the surface; t on a miss is +inf by contract (masked)."""
    import jax.numpy as jnp

    from .. import geometry as G

    box = G.box_mesh(size=(2.0, 2.0, 1.0))

    def bvh_getter():
        # One BVH per case and dtype, built eagerly even when first asked
        # for inside a trace (else it would hold that trace's tracers).
        import jax

        cache = {}

        def get(dtype):
            key = np.dtype(dtype).name
            if key not in cache:
                with jax.ensure_compile_time_eval():
                    cache[key] = G.build_bvh(box, dtype=dtype)
            return cache[key]

        return get

    # Rays aimed at the top face (z = 0.5) from above at incidence θ, at
    # the face centre, at an edge (x = 1) and at a corner; plus rays that
    # start on the surface and point outward (must miss).
    inc = list(ax.incidence_deg)
    targets = {"centre": (0.0, 0.0), "edge": (1.0, 0.0), "corner": (1.0, 1.0), "near_edge": (1.0 - 1e-6, 0.3)}
    pts, labels = product_grid(incidence_deg=inc, target=list(targets), start=["above", "on_surface_out"])

    def origin(p):
        x, y = targets[p["target"]]
        d = incident_direction(p["incidence_deg"])
        hitp = np.array([x, y, 0.5])
        return hitp - 3.0 * d if p["start"] == "above" else hitp

    def direction(p):
        d = incident_direction(p["incidence_deg"])
        return d if p["start"] == "above" else -d

    inp = _stack(pts, {"origin": origin, "direction": direction})

    get_bvh_hit = bvh_getter()
    get_bvh_dist = bvh_getter()

    def hit_fn(p):
        h = G.intersect(get_bvh_hit(p["origin"].dtype), p["origin"], p["direction"], jnp.zeros((), p["origin"].dtype) + 1e-4)
        return {"t": jnp.where(h.hit, h.t, 0), "u": h.u, "v": h.v, "normal": h.normal_geometric, "point": h.point, "hit": h.hit}

    def dist_fn(p):
        x_in = np.asarray([0.2, -0.1, 0.0], p["origin"].dtype)
        return G.distance_to_surface(get_bvh_dist(p["origin"].dtype), x_in, -p["direction"])

    cases = [
        Case("geometry.intersect", "geometry", hit_fn, inp, labels, ("origin", "direction")),
        Case("geometry.distance_to_surface", "geometry", dist_fn, inp, labels, ("direction",)),
    ]
    return cases


def all_cases(ax: Axes, groups) -> tuple[list[Case], list[str]]:
    makers = {"optics": optics_cases, "scatter": scatter_cases, "geometry": geometry_cases, "render": render_cases}
    cases, notes = [], []
    for gname in groups:
        cases.extend(makers[gname](ax))
    return cases, notes
