"""The same scene rendered with and without double refraction.

The isotropic variant is the scene's medium with Δn = 0 in every band (the
ordinary index everywhere), so the difference isolates what birefringence
does to the image (Gao & Xiao, Figs. 5–7). Both variants share the
visibility and irradiance passes (camera, mesh and light only).
"""

import dataclasses

import numpy as np

__all__ = ["VARIANTS", "pair_timings", "render_birefringence_pair"]

VARIANTS = ("birefringent", "isotropic")
_TERMS = ("total", "single_o", "single_e", "multiple", "specular", "background")


def render_birefringence_pair(scene, render, *, timings=None, log=None):
    """Render ``scene`` with ``[render]`` settings twice: ``"birefringent"``
    (its medium) and ``"isotropic"`` (Δn = 0), timed in ``timings`` under
    ``<variant>.<stage>``; with ``render.check_recompile``, once more with new
    material values (σs × 0.9, σa × 1.5) to record that nothing recompiles.

    Spectral (``render.color = "spectral"``): the term images are converted
    to linear sRGB (:func:`birefjax.render.bands_to_srgb`) and each
    variant's band totals are kept apart.

    Returns ``{"variants": {name: images}, "band_totals": {name: (H, W, bands)},
    "gather_pairs": {name: visible pixels × samples × channels gathered},
    "rerender": {"compile_s", "run_s"} or None, "wavelengths_nm": array or None,
    "gather": {"method", "accuracy"}}`` (which multiple-scattering gather ran).
    """
    import jax.numpy as jnp

    from ..render import render_image
    from ..render.spectral import band_wavelengths, bands_to_srgb
    from ..timing import Timings
    from .build import render_settings

    log = log or (lambda msg: None)
    spectral = render.color == "spectral"
    wl = band_wavelengths(render.bands, render.range_nm) if spectral else None
    dn = np.asarray(scene.medium.delta_n)
    variants, band_totals, gather_pairs = {}, {}, {}
    vis = irr = None
    if render.multiple and render.gather in ("tree", "auto"):
        from ..render import with_sample_tree

        scene = with_sample_tree(scene)  # once for both variants and the re-render (geometry only)
    for name, bire in zip(VARIANTS, (True, False), strict=True):
        st = render_settings(render, dn, birefringent=bire)
        sc = scene if bire else dataclasses.replace(scene, medium=dataclasses.replace(scene.medium, delta_n=jnp.zeros_like(scene.medium.delta_n)))
        log(f"rendering {name} (single_e traced: {st.single_e})")
        out = render_image(sc, st, timings=timings, prefix=f"{name}.", visibility=vis, irradiance=irr, block=render.block, fast_compile=render.fast_compile)
        vis = out.pop("visibility")
        irr = out.pop("irradiance")
        gather_pairs[name] = (int(out["n_visible"]) * int(irr.shape[0]) * int(np.prod(irr.shape[1:]))) if st.multiple and irr is not None else 0
        if spectral:
            band_totals[name] = out["total"]
            for term in _TERMS:
                out[term] = bands_to_srgb(out[term], wl)
        variants[name] = out
    rerender = None
    if render.check_recompile:
        t2 = Timings()
        med2 = dataclasses.replace(scene.medium, sigma_s=scene.medium.sigma_s * 0.9, sigma_a=scene.medium.sigma_a * 1.5)
        render_image(dataclasses.replace(scene, medium=med2), render_settings(render, dn), timings=t2, prefix="rerender.",
                     visibility=vis, irradiance=irr, block=render.block, fast_compile=render.fast_compile)
        rerender = {"compile_s": t2.total(".compile_s"), "run_s": t2.total(".run_s")}
        log(f"re-render with new material values: compile {rerender['compile_s']:.3f} s, run {rerender['run_s']:.2f} s")
    from .build import gather_record

    return {"variants": variants, "band_totals": band_totals, "gather_pairs": gather_pairs, "rerender": rerender,
            "wavelengths_nm": wl, "gather": gather_record(render_settings(render, dn), variants["birefringent"].get("gather_method"))}


def pair_timings(stages: dict, pair: dict) -> dict:
    """Cost summary of :func:`render_birefringence_pair` from the stage
    timings ``stages`` (``Timings.values``): run and compile seconds per
    variant, the with/without cost ratio (the shared visibility and
    irradiance passes, timed under the first variant, are added to the
    second), the shading-stage ratio, the re-render cost, which gather ran
    (``gather``: method and accuracy), and
    ``gather_pairs`` / ``gather_pairs_per_s`` per variant."""
    tv = stages

    def stage_sum(prefix, suffix=".run_s"):
        return sum(v for k, v in tv.items() if k.startswith(prefix) and k.endswith(suffix))

    run_b = stage_sum("birefringent.")
    run_i = stage_sum("isotropic.")
    vis_run = tv.get("birefringent.visibility.run_s", 0.0) + tv.get("birefringent.irradiance.run_s", 0.0)
    gp = pair["gather_pairs"]
    return {
        "stages": dict(tv),
        "birefringent_run_s": run_b,
        "isotropic_run_s": run_i + vis_run,
        "cost_ratio_run": (run_b / (run_i + vis_run)) if run_i + vis_run > 0 else None,
        "cost_ratio_shading_run": (tv.get("birefringent.shade.run_s", 0) / tv["isotropic.shade.run_s"]) if tv.get("isotropic.shade.run_s") else None,
        "birefringent_compile_s": stage_sum("birefringent.", ".compile_s"),
        "isotropic_compile_s": stage_sum("isotropic.", ".compile_s"),
        "rerender_new_material": pair["rerender"],
        "gather": pair.get("gather"),
        # gather_pairs = visible pixels × mesh samples × channels of the equivalent dense sum (the gather
        # itself leaves the unlit samples out, and the tree takes far clusters whole).
        "gather_pairs": gp,
        "gather_pairs_per_s": {k: (v / tv[f"{k}.gather.run_s"]) if v and tv.get(f"{k}.gather.run_s") else None for k, v in gp.items()},
    }
