"""Names that moved in issue 24 still read from their old places for one
release, with a DeprecationWarning, and are the same objects."""

import pytest


def test_runs_compile_names_moved_to_cache_and_timing():
    from birefjax import cache, runs, timing

    for name, home in (("compile_cached", cache), ("compile_cache_info", cache), ("time_jit", timing),
                       ("run_compiled", timing)):
        with pytest.warns(DeprecationWarning, match=f"birefjax.runs.{name} moved"):
            assert getattr(runs, name) is getattr(home, name)
    assert runs.Timings is timing.Timings  # re-exported (RunContext records one)


def test_scene_rgb_nm_is_the_render_primaries():
    from birefjax import scene
    from birefjax.render.spectral import RGB_PRIMARY_WAVELENGTHS_NM

    with pytest.warns(DeprecationWarning, match="RGB_PRIMARY_WAVELENGTHS_NM"):
        assert scene.RGB_NM is RGB_PRIMARY_WAVELENGTHS_NM


def test_crystal_range_check_runs_at_config_load():
    """The schema (stdlib only) runs the crystal check that scene.build adds."""
    from birefjax.config import ConfigError, build
    from birefjax.scene import RenderConfig, check_dispersion
    from birefjax.scene.sections import _ADDED_CHECKS

    assert check_dispersion in _ADDED_CHECKS[RenderConfig]
    with pytest.raises(ConfigError, match="calcite dispersion range"):
        build(RenderConfig, {"color": "spectral", "range_nm": [150.0, 700.0], "dispersion": "calcite"})
