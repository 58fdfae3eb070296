"""Bad input of a mesh Monte Carlo run, before anything computes (issue 15):
:func:`birefjax.montecarlo.check_mesh_source` (NumPy) and the ``mesh_truth``
config through ``birefjax check`` / ``run`` — an open or inward-wound mesh,
a beam that misses the mesh, a beam from inside → one line naming the
problem, exit 2.

Reference for the entry point: the closed-form ray–box (slab) intersection
(Kay & Kajiya, SIGGRAPH 1986).
"""

import contextlib
import io
from pathlib import Path

import numpy as np
import pytest

from birefjax.cli import main
from birefjax.errors import InputError
from birefjax.geometry import DirectionalLight, box_mesh, cup_mesh
from birefjax.montecarlo import PencilBeam, check_mesh_source

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "configs" / "mesh_truth.toml"


def test_check_mesh_source_entry_point_and_refusals():
    """A beam into a box enters where the slab test says; a missing beam, a beam
    from inside and an unknown source are refused (one line)."""
    box = box_mesh((2.0, 4.0, 6.0), center=(1.0, 0.0, 0.0))
    o, d = np.array([5.0, 0.3, -0.2]), np.array([-1.0, 0.1, 0.05])
    d = d / np.linalg.norm(d)
    lo, hi = box.bounds
    t_in = np.max(np.minimum((lo - o) / d, (hi - o) / d))
    np.testing.assert_allclose(check_mesh_source(box, PencilBeam(o, d)), o + t_in * d, atol=1e-12)
    cases = [
        (PencilBeam((5.0, 0.0, 0.0), (1.0, 0.0, 0.0)), "misses the mesh"),
        (PencilBeam((1.0, 0.0, 0.0), (1.0, 0.0, 0.0)), "starts inside the mesh"),
        ("sun", "expected montecarlo.PencilBeam"),
    ]
    for src, words in cases:
        with pytest.raises(InputError, match=words) as e:
            check_mesh_source(box, src)
        assert "\n" not in str(e.value)
    assert check_mesh_source(box, DirectionalLight((0.0, 0.0, 1.0), 1.0)) is None


def test_check_mesh_source_cup_wall_from_inside():
    """The cup: a beam started inside its 3 mm wall is refused; one from the cup's
    hollow (outside the solid) towards the inner wall is a valid source."""
    cup = cup_mesh(n_segments=24, n_rings=4)
    with pytest.raises(InputError, match="starts inside"):
        check_mesh_source(cup, PencilBeam((0.0, -28.5, 30.0), (0.0, 1.0, 0.0)))
    p = check_mesh_source(cup, PencilBeam((0.0, 0.0, 30.0), (0.0, -1.0, 0.0)))
    assert 26.0 < -p[1] < 27.1  # the inner wall (r = 27 mm at the vertices, facets inside it)


def _call(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def _write_obj(path, v, f):
    path.write_text("".join(f"v {a} {b} {c}\n" for a, b, c in v) + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f))
    return path.name


@pytest.mark.precision_pinned
def test_mesh_truth_cli_refuses_bad_input(tmp_path):
    """`birefjax check` and `run` on configs/mesh_truth.toml: each bad input gives exit 2
    and one line naming it; no run folder is made."""
    box = box_mesh((10.0, 10.0, 10.0), center=(0.0, 0.0, 5.0))
    open_obj = _write_obj(tmp_path / "open.obj", box.vertices, box.faces[:-1])
    inward_obj = _write_obj(tmp_path / "inward.obj", box.vertices, box.faces[:, ::-1])
    cfg = tmp_path / "mesh_truth.toml"
    cfg.write_text(CONFIG.read_text())
    cases = [
        (["--set", f"scene.mesh='{open_obj}'"], "open boundary"),
        (["--set", f"scene.mesh='{inward_obj}'"], "normals point inward"),
        (["--set", "probe.direction=[0.0, -1.0, 0.0]"], "probe: source: the pencil beam misses the mesh"),
        (["--set", "probe.origin=[0.0, -28.5, 30.0]"], "probe: source: the pencil beam starts inside the mesh"),
    ]
    for extra, words in cases:
        for cmd in ("check", "run"):
            out_dir = tmp_path / "run_out"
            argv = [cmd, str(cfg), *extra] + (["--out", str(out_dir)] if cmd == "run" else [])
            rc, _, err = _call(argv)
            assert rc == 2, (cmd, extra, err)
            assert len(err.splitlines()) == 1 and words in err, (cmd, extra, err)
            assert not out_dir.exists()
    rc, out, err = _call(["check", str(cfg)])
    assert rc == 0 and out.startswith("ok:"), err
