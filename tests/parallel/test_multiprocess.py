"""Issue 16's multi-host path (``jax.distributed``), as far as one machine
allows: two processes of one CPU device each, joined through a coordinator
on localhost, run the Monte Carlo, the batched fits and the tree gather's
interaction lists (direct and in the renderer's multiple scattering) on the
2 global devices; the reference is one process on 2 forced host devices,
the same device count, so the numbers must be the same bitwise (each device
runs the same program on its block; the outputs are gathered to every
process with ``multihost_utils.process_allgather``).

Costs 3 short concurrent processes (~85 s of CPU, mostly compiles), so it
is a slow test (CI's time budget): ``pytest -m slow -n 0 tests/parallel/test_multiprocess.py``."""

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = Path(__file__).with_name("_multiprocess_checks.py")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith("BIREFJAX_") and k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    env.update(extra)
    return env


def _result(p):
    out, err = p.communicate(timeout=600)
    assert p.returncode == 0, err[-4000:]
    return json.loads(out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def runs():
    port = _free_port()
    dist = dict(BIREFJAX_COORDINATOR=f"127.0.0.1:{port}", BIREFJAX_NUM_PROCESSES="2")
    launch = lambda env: subprocess.Popen([sys.executable, str(SCRIPT)], cwd=ROOT, text=True, stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE, env=env)
    procs = [launch(_env(**dist, BIREFJAX_PROCESS_ID=str(i))) for i in range(2)]
    procs.append(launch(_env(XLA_FLAGS="--xla_force_host_platform_device_count=2")))  # the reference, alongside
    try:
        *multi, ref = [_result(p) for p in procs]
    finally:
        for p in procs:
            p.kill()
    return multi, ref


def test_two_processes_see_two_global_devices(runs):
    multi, ref = runs
    assert [m["process"] for m in multi] == [0, 1]
    assert all(m["processes"] == 2 and m["global"] == 2 and m["local"] == 1 for m in multi)
    assert ref["processes"] == 1 and ref["global"] == 2


def test_two_processes_equal_one_process_on_two_devices(runs):
    multi, ref = runs
    for m in multi:
        assert m["mc_n_devices"] == 2 and m["fit_n_devices"] == 2
        assert m["mc"] == ref["mc"]  # bitwise: same key, same device count
        assert m["fit"] == ref["fit"]
    assert ref["fit_truth_err"] < 0.05  # the fits recover the profiles' σa (1 % noise)


def test_tree_gather_lists_two_processes(runs):
    """The interaction lists' query blocks split over the devices of both
    processes (gather_tree and the renderer's tree gather): bitwise one
    process on 2 forced devices, whose split equals one device bitwise
    (test_split.py)."""
    multi, ref = runs
    for m in multi:
        assert m["tree"] == ref["tree"]
        assert m["render_n_devices"] == 2 and m["stages"]["render.gather"] == 2
        assert m["render_multiple"] == ref["render_multiple"]
    assert max(max(max(px) for px in row) for row in ref["render_multiple"]) > 0  # a lit cup, not an empty image
