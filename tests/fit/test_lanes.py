"""Lane compaction (birefjax.fit.lanes): the lanes still iterating move into
smaller chunks with their solver state, and every lane's fit is the one of
the plain chunked path, i.e. optimistix's own ``least_squares`` loop vmapped
over a chunk (an independent implementation of the same iteration).
"""

import jax.numpy as jnp
import numpy as np
import pytest

from birefjax.errors import InputError
from birefjax.fit import fit_profiles

from ._models import TOY, TRUE

MAX_STEPS_CODE = 7  # optimistix RESULTS.nonlinear_max_steps_reached


@pytest.mark.slow  # 14 s in CI: lane compaction against the plain batch
@pytest.mark.single_pass
def test_compaction_gives_the_same_fits():
    """40 lanes (per-lane grids, so the gathered inputs include x) from starts
    spread over three decades: step counts from a few to the cap of 30, so
    that chunks of 32 hand half their lanes on to chunks of 16 (compaction 2)
    and some lanes stop at max_steps. Same steps, result codes, success, and
    values as each chunk running to its slowest lane (measured bitwise)."""
    B, n = 40, 24
    rng = np.random.default_rng(1)
    dt = jnp.zeros(()).dtype
    r = np.linspace(0.1, 4.0, n)[None, :] * np.linspace(0.8, 1.2, B)[:, None]
    Y = np.asarray(TOY.fn(TRUE, jnp.asarray(r, dt))) * (1 + 0.01 * rng.standard_normal((B, n)))
    Y = jnp.asarray(Y, dt)
    init = {"sigma_a": jnp.asarray(np.geomspace(0.05, 50, B), dt), "sigma_s_prime": jnp.ones(B, dt)}
    kw = dict(model=TOY, init=init, chunk_size=32, max_steps=30)
    old = fit_profiles(r, Y, 0.01 * Y, compaction=None, **kw)
    new = fit_profiles(r, Y, 0.01 * Y, compaction=2, **kw)
    assert np.sum(old.steps > np.median(old.steps)) >= 8 and np.any(old.result == MAX_STEPS_CODE)
    np.testing.assert_array_equal(new.steps, old.steps)
    np.testing.assert_array_equal(new.result, old.result)
    np.testing.assert_array_equal(new.success, old.success)
    tol = 1e-5 if dt == jnp.float32 else 1e-12
    for k in TRUE:
        np.testing.assert_allclose(new.params[k], old.params[k], rtol=tol)
        np.testing.assert_allclose(new.stderr[k], old.stderr[k], rtol=10 * tol)
    np.testing.assert_allclose(new.chi2, old.chi2, rtol=10 * tol)
    assert new.n_devices == old.n_devices == 1 and len(new) == B


def test_bad_compaction_is_named():
    r = np.linspace(0.1, 4.0, 8)
    Y = np.ones((2, 8))
    for bad in (1, -3, 2.5, True):
        with pytest.raises(InputError, match="compaction"):
            fit_profiles(r, Y, model=TOY, compaction=bad)
