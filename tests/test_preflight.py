"""`check` refuses what `run` would, before heavy work (issue 29).

The property: for generated configs, ``check`` exits 2 exactly when ``run``
exits 2 before its first compiled program ("heavy work": the first JAX trace,
caught with a ``jax.monitoring`` listener that stops the run), and then the
error is the only line on stderr and no run folder is left. A refusal that
only ``run`` makes (e.g. inside the experiment, after the "running →" line),
or one that ``check`` makes and ``run`` does not, fails it.
"""

import contextlib
import io
import tempfile
from pathlib import Path

import jax
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from birefjax import cli

ROOT = Path(__file__).resolve().parent.parent
CUP = ROOT / "configs" / "paper_cup.toml"


class _Stopped(BaseException):
    """Raised from inside the run at its first JAX trace (not an Exception: no handler swallows it)."""


_ARMED = [False]


def _stop_at_first_trace(event, duration, **kw):
    if _ARMED[0] and "trace" in event:
        _ARMED[0] = False
        raise _Stopped(event)


jax.monitoring.register_event_duration_secs_listener(_stop_at_first_trace)


def _cli(args):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = cli.main([str(a) for a in args])
        except _Stopped:
            rc = "stopped"
    return rc, err.getvalue()


def run_until_heavy(args):
    """``birefjax run ARGS`` in-process, stopped at its first JAX trace."""
    jax.clear_caches()  # every example traces afresh (the in-memory caches would skip the trace)
    _ARMED[0] = True
    try:
        return _cli(["run", *args])
    finally:
        _ARMED[0] = False


OVERRIDES = st.fixed_dictionaries({
    "render.profile": st.sampled_from(['"dipole"', '"mc_table"', '"pbd"', '"no_such_profile"']),
    "medium.g": st.sampled_from(["0.0", "0.5", "0.99"]),
    "medium.n_o": st.sampled_from(["1.61", "1.3", "2.5"]),
    "medium.sigma_s": st.sampled_from(["[0.7]", "[0.0]"]),
    "medium.sigma_a": st.sampled_from(["[0.014]", "[0.0]"]),
    "run.devices": st.sampled_from(["0", "1", "64"]),
})


@pytest.mark.precision_pinned
@settings(max_examples=8, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
@given(OVERRIDES)
def test_check_refuses_exactly_what_run_refuses(over):
    sets = [a for k, v in over.items() for a in ("--set", f"{k}={v}")]
    rc_check, err_check = _cli(["check", CUP, "--smoke", *sets])
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "run"
        rc_run, err_run = run_until_heavy([CUP, "--smoke", "--quiet", "--out", out, *sets])
        assert (rc_check == 2) == (rc_run == 2), (over, rc_check, err_check, rc_run, err_run)
        if rc_run == 2:
            assert len(err_run.strip().splitlines()) == 1 and err_run.startswith("birefjax: error: "), err_run
            assert err_run == err_check
            assert not out.exists() and not list(Path(d).iterdir())
        else:
            assert rc_run == "stopped", (rc_run, err_run)
