"""birefjax: rendering and measuring translucent birefringent materials in JAX.

Units throughout: lengths in millimetres (mm), coefficients in mm⁻¹, angles in
radians (degrees only where a name says ``_deg``), wavelengths in nanometres.

Subpackages are imported lazily so that ``import birefjax`` (and the CLI's
``--help``) does not start JAX:

- ``birefjax.optics``     uniaxial refraction, walk-off, Fresnel split, exit/TIR
- ``birefjax.materials``  crystal dispersion presets and measured scattering media
- ``birefjax.scatter``    phase functions, dipole family, single scattering
- ``birefjax.montecarlo`` photon random walk ground truth for slabs
- ``birefjax.geometry``   meshes, ray casting, mesh sample sets
- ``birefjax.render``     cameras, slices and images
- ``birefjax.fit``        parameter fitting with optimistix
- ``birefjax.color``      spectral bands → CIE XYZ → sRGB
- ``birefjax.cache``      compile caches: persistent (``birefjax.enable_cache()``) and in-process
- ``birefjax.timing``     stage timings, compile and run apart
- ``birefjax.atomic``     atomic file writes; ``birefjax.provenance`` git revision, versions
- ``birefjax.experiment`` the contract between ``birefjax run`` and an experiment module
- ``birefjax.export``     a material TOML → pbrt-v4 / Mitsuba 3 scene fragments
"""

import importlib

__version__ = "0.1.0"

_SUBMODULES = {
    "optics",
    "materials",
    "scatter",
    "montecarlo",
    "geometry",
    "render",
    "fit",
    "color",
    "medium",
    "config",
    "runs",
    "io",
    "viz",
    "cache",
    "export",
    "atomic",
    "provenance",
    "timing",
    "experiment",
}


def enable_cache(path=None):
    """Reuse compiled XLA programs across processes: JAX's persistent
    compilation cache in ``path`` (default ``$JAX_COMPILATION_CACHE_DIR``,
    else ``$XDG_CACHE_HOME/birefjax/jax-cache`` or ``~/.cache/birefjax/jax-cache``),
    caching every program however small. Returns the folder, or ``None`` when
    ``BIREFJAX_CACHE=0`` switches it off. Imports JAX (``import birefjax``
    alone does not); see :mod:`birefjax.cache`."""
    from .cache import enable_cache as _enable

    return _enable(path)


def __getattr__(name):
    if name in _SUBMODULES:
        return importlib.import_module(f"birefjax.{name}")
    raise AttributeError(f"module 'birefjax' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | _SUBMODULES)
