"""`birefjax export` (issue 17): a material TOML → pbrt-v4 / Mitsuba 3 text,
checked by parsing what is written (a small tokenizer of pbrt's scene syntax,
``xml.etree`` for Mitsuba) against values computed by hand here.

The reference numbers: σs = σs′/(1 − g) (similarity relation, Jensen et al.
2001, SIGGRAPH, §2), σt = σa + σs, albedo = σs/σt (Mitsuba 3 homogeneous
plugin documentation: the medium is parametrised by albedo and σt), pbrt-v4's
subsurface material and homogeneous medium take σa, σs and ``scale``
(pbrt-v4 materials.cpp / media.cpp), mm⁻¹ × 1000 = m⁻¹.
"""

import json
import re
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from birefjax import cli

ROOT = Path(__file__).resolve().parent.parent

# σs′ per channel and g = 0.9 → σs = σs′ / 0.1 = (7.4, 8.8, 10.1) mm⁻¹
SIGMA_A = (0.032, 0.17, 0.48)
SIGMA_S_PRIME = (0.74, 0.88, 1.01)
SIGMA_S = (7.4, 8.8, 10.1)
SIGMA_T = (7.432, 8.97, 10.58)
ALBEDO = (7.4 / 7.432, 8.8 / 8.97, 10.1 / 10.58)

# the text fit_profile writes (fitted_medium.toml: a comment header + [medium])
FITTED = """\
# fitted by birefjax fit_profile: success=True (successful); chi2_red=1.505; model=dipole
# sigma_a = 0.0318092 +- 0.000182
# sigma_s_prime = 0.742409 +- 0.00245
[medium]
sigma_a = [
    0.03180916979908943,
]
sigma_s = [
    1.4848182201385498,
]
g = 0.5
n_o = 1.3
delta_n = 0.0
optic_axis = [
    0.0,
    0.0,
    1.0,
]
n_outside = 1.0
"""


def _material(tmp_path, *, delta_n=0.0, extra_top="", extra_medium="", name="mat.toml"):
    p = tmp_path / name
    p.write_text(
        f"{extra_top}[medium]\nsigma_a = {list(SIGMA_A)}\nsigma_s_prime = {list(SIGMA_S_PRIME)}\ng = 0.9\n"
        f"n_o = 1.729\ndelta_n = {delta_n}\noptic_axis = [0.6, 0.0, 0.8]\nn_outside = 1.33\n{extra_medium}"
    )
    return p


def _pbrt_tokens(text):
    """pbrt's scene syntax: ``#`` comments to the end of a line, quoted
    strings, brackets, bare words and numbers."""
    text = re.sub(r"#[^\n]*", "", text)
    return re.findall(r'"[^"]*"|\[|\]|[^\s\[\]"]+', text)


def _pbrt_statements(text):
    """``[(directive, name, {(type, param): [values]})]`` of ``MakeNamed*`` statements."""
    toks = _pbrt_tokens(text)
    out, i = [], 0
    while i < len(toks):
        directive, name = toks[i], toks[i + 1].strip('"')
        assert directive in {"MakeNamedMaterial", "MakeNamedMedium"}, directive
        i += 2
        params = {}
        while i < len(toks) and toks[i].startswith('"'):
            ptype, pname = toks[i].strip('"').split()
            i += 1
            vals = []
            if toks[i] == "[":
                i += 1
                while toks[i] != "]":
                    vals.append(toks[i])
                    i += 1
                i += 1
            else:
                vals.append(toks[i])
                i += 1
            vals = [v.strip('"') if ptype == "string" else float(v) for v in vals]
            params[(ptype, pname)] = vals
        out.append((directive, name, params))
    return out


def _export(args, capsys):
    rc = cli.main(["export", *map(str, args)])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_pbrt_values(tmp_path, capsys):
    """pbrt-v4: σa, σs = σs′/(1−g) in mm⁻¹, scale = 1000 for a metre scene,
    g, and eta = n_o / n_outside = 1.729 / 1.33 = 1.3 on both the subsurface
    material and the medium's dielectric boundary."""
    mat = _material(tmp_path)
    out = tmp_path / "mat.pbrt"
    rc, _, err = _export([mat, "--to", "pbrt", "--scene-unit", "m", "--out", out], capsys)
    assert rc == 0 and err == ""
    st = {name: (d, p) for d, name, p in _pbrt_statements(out.read_text())}
    assert set(st) == {"mat_subsurface", "mat_medium", "mat_boundary"}
    d, p = st["mat_subsurface"]
    assert d == "MakeNamedMaterial" and p[("string", "type")] == ["subsurface"]
    np.testing.assert_allclose(p[("rgb", "sigma_a")], SIGMA_A, rtol=1e-8)
    np.testing.assert_allclose(p[("rgb", "sigma_s")], SIGMA_S, rtol=1e-8)
    assert p[("float", "scale")] == [1000.0] and p[("float", "g")] == [0.9]
    np.testing.assert_allclose(p[("float", "eta")], [1.3], rtol=1e-8)
    d, p = st["mat_medium"]
    assert d == "MakeNamedMedium" and p[("string", "type")] == ["homogeneous"]
    np.testing.assert_allclose(p[("rgb", "sigma_s")], SIGMA_S, rtol=1e-8)
    assert p[("float", "scale")] == [1000.0] and p[("float", "g")] == [0.9]
    d, p = st["mat_boundary"]
    assert p[("string", "type")] == ["dielectric"]
    np.testing.assert_allclose(p[("float", "eta")], [1.3], rtol=1e-8)
    assert "mm^-1" in out.read_text() and "1 m = 1000 mm" in out.read_text()


def test_mitsuba_values(tmp_path, capsys):
    """Mitsuba 3: albedo = σs/σt, sigma_t × scale = σt in m⁻¹ (σt mm⁻¹ × 1000),
    hg phase with g, dielectric int_ior = n_o = 1.729, ext_ior = n_outside."""
    mat = _material(tmp_path)
    rc, _, err = _export([mat, "--to", "mitsuba", "--scene-unit", "m"], capsys)
    assert rc == 0 and err == ""
    root = ET.parse(tmp_path / "mat.xml").getroot()
    assert root.tag == "scene" and root.get("version", "").startswith("3.")
    med = root.find("medium[@id='mat_medium']")
    assert med.get("type") == "homogeneous"
    vals = {e.get("name"): e.get("value") for e in med if e.tag in ("rgb", "float")}

    def rgb(v):
        return [float(x) for x in v.split(",")]

    np.testing.assert_allclose(rgb(vals["albedo"]), ALBEDO, rtol=1e-8)
    sigma_t = np.array(rgb(vals["sigma_t"]))
    assert np.all((0 <= sigma_t) & (sigma_t <= 1))
    np.testing.assert_allclose(sigma_t * float(vals["scale"]), np.array(SIGMA_T) * 1000, rtol=1e-8)
    phase = med.find("phase")
    assert phase.get("type") == "hg" and float(phase.find("float[@name='g']").get("value")) == 0.9
    bsdf = root.find("bsdf[@id='mat_boundary']")
    assert bsdf.get("type") == "dielectric"
    ior = {e.get("name"): float(e.get("value")) for e in bsdf}
    assert ior == {"int_ior": 1.729, "ext_ior": 1.33}


def test_fit_profile_text_in_mm_scene(tmp_path, capsys):
    """The text fit_profile writes (σs already = σs′/(1−g)) goes through as is:
    a mm scene has scale 1 (pbrt) and scale = σt (Mitsuba, σt = σa + σs)."""
    mat = tmp_path / "fitted_medium.toml"
    mat.write_text(FITTED)
    rc, out, err = _export([mat, "--to", "pbrt", "--out", "-"], capsys)
    assert rc == 0 and err == ""
    (_, _, p), *_ = _pbrt_statements(out)
    np.testing.assert_allclose(p[("rgb", "sigma_s")], [1.4848182201385498] * 3, rtol=1e-8)
    assert p[("float", "scale")] == [1.0] and p[("float", "eta")] == [1.3]
    assert "fit adequate: unknown" in out
    rc, out, err = _export([mat, "--to", "mitsuba", "--out", "-"], capsys)
    med = ET.fromstring(out).find("medium")
    scale = float(med.find("float[@name='scale']").get("value"))
    np.testing.assert_allclose(scale, 0.03180916979908943 + 1.4848182201385498, rtol=1e-8)


@pytest.mark.parametrize("fmt", ["pbrt", "mitsuba"])
def test_delta_n_is_said_to_be_dropped(tmp_path, capsys, fmt):
    """Δn ≠ 0: the output's comment and one stderr line say that Δn and the
    optic axis are not exported; the index written is n_o."""
    mat = _material(tmp_path, delta_n=-0.172)
    rc, out, err = _export([mat, "--to", fmt, "--out", "-"], capsys)
    assert rc == 0
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "delta_n = -0.172" in lines[0] and "optic axis" in lines[0]
    assert "NOT EXPORTED: delta_n = -0.172" in out and "0.6, 0, 0.8" in out


def test_adequate_false_warns_true_does_not(tmp_path, capsys):
    bad = _material(tmp_path, extra_top="adequate = false\n", name="bad.toml")
    rc, out, err = _export([bad, "--to", "pbrt", "--out", "-"], capsys)
    assert rc == 0 and "not adequate" in err and len(err.strip().splitlines()) == 1
    assert "fit adequate: FALSE" in out
    good = _material(tmp_path, extra_medium="adequate = true\n", name="good.toml")
    rc, out, err = _export([good, "--to", "mitsuba", "--out", "-"], capsys)
    assert rc == 0 and err == "" and "fit adequate: true" in out


@pytest.mark.parametrize(
    "text, what",
    [
        (b"[medium\nsigma_a = 1", "not valid TOML"),
        (b"\xff\xfe[medium]", "not UTF-8"),
        (b"[fit]\nx = 1\n", "no [medium] table"),
        (b"[medium]\nsigma_aa = [0.1]\n", "medium.sigma_aa: unknown key (did you mean 'sigma_a'?)"),
        (b"[medium]\nsigma_a = [0.1, 0.2]\nsigma_s = [1.0, 2.0]\n", "medium.sigma_a: the export writes RGB"),
        (b"[medium]\nn_o = 0.5\n", "medium.n_o: must be >= 1"),
        (b"[medium]\nsigma_s_prime = [1.0]\ng = 1.0\n", "medium.g"),
        (b"[medium]\nsigma_s = [1.0]\nsigma_s_prime = [1.0]\n", "not both"),
        (b"adequate = 'no'\n[medium]\n", "adequate: must be true or false"),
    ],
)
def test_bad_material_one_line_exit_2(tmp_path, capsys, text, what):
    mat = tmp_path / "m.toml"
    mat.write_bytes(text)
    rc, out, err = _export([mat, "--to", "mitsuba"], capsys)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "m.toml" in lines[0] and what in lines[0], lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.toml"]


def test_missing_file_and_overwrite(tmp_path, capsys):
    rc, _, err = _export([tmp_path / "none.toml", "--to", "pbrt"], capsys)
    assert rc == 2 and "none.toml: material file not found" in err
    mat = _material(tmp_path)
    out = tmp_path / "sub" / "x.pbrt"
    assert _export([mat, "--to", "pbrt", "--out", out], capsys)[0] == 0
    first = out.read_text()
    mat.write_text(mat.read_text().replace("g = 0.9", "g = 0.5"))
    rc, _, err = _export([mat, "--to", "pbrt", "--out", out], capsys)
    assert rc == 2 and "x.pbrt: exists; pass --overwrite" in err and out.read_text() == first
    assert _export([mat, "--to", "pbrt", "--out", out, "--overwrite"], capsys)[0] == 0
    assert '"float g" [ 0.5 ]' in out.read_text()
    assert sorted(p.name for p in out.parent.iterdir()) == ["x.pbrt"]  # no temp file left
    rc, _, err = _export([mat, "--to", "pbrt", "--out", mat, "--overwrite"], capsys)
    assert rc == 2 and "material file itself" in err


def test_export_help_explains_units_and_loss(capsys):
    with pytest.raises(SystemExit):
        cli.main(["export", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "mm^-1" in text and "delta_n" in text and "--scene-unit" in text and "adequate" in text


@pytest.mark.slow
def test_fit_profile_run_exports(tmp_path, capsys, monkeypatch):
    """A real fit_profile smoke run with g = 0.8 → Mitsuba: albedo × σt × 1
    reproduces σs = σs′/(1 − g) of the fit report (mm scene)."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    from birefjax import cache

    run = tmp_path / "run"
    with cache.preserved_setting():
        rc = cli.main(["run", str(ROOT / "configs" / "fit_profile.toml"), "--smoke", "--quiet", "--out", str(run),
                       "--set", "material.g=0.8"])
    assert rc == 0
    rep = json.loads((run / "fit_report.json").read_text())
    tomllib.loads((run / "fitted_medium.toml").read_text())
    capsys.readouterr()
    rc, out, err = _export([run / "fitted_medium.toml", "--to", "mitsuba", "--out", "-"], capsys)
    assert rc == 0
    med = ET.fromstring(out).find("medium")
    albedo = float(med.find("rgb[@name='albedo']").get("value").split(",")[0])
    scale = float(med.find("float[@name='scale']").get("value"))
    sigma_s = rep["params"]["sigma_s_prime"] / (1 - 0.8)
    np.testing.assert_allclose(albedo * scale, sigma_s, rtol=1e-6)
    np.testing.assert_allclose(scale - albedo * scale, rep["params"]["sigma_a"], rtol=1e-5)


def test_the_fit_verdict_travels_as_keys(tmp_path, capsys):
    """Issue 29 item 2: ``fitted_medium_toml`` writes ``[fit]`` with
    ``success``/``adequate`` as keys; export warns for either being false and
    says why (the solver's message, the adequacy note); a file without the
    keys still exports ("unknown")."""
    from types import SimpleNamespace

    from birefjax.fit import fitted_medium_toml, medium_table

    med = medium_table(sigma_a=0.03, sigma_s_prime=0.7, g=0.0, n_o=1.3, delta_n=0.0, optic_axis=(0, 0, 1),
                       n_outside=1.0)
    fit = SimpleNamespace(success=False, message="nonlinear_max_steps_reached", reduced_chi2=812.0, adequate=False,
                          adequacy_note="the model 'dipole' does not describe the data", free=("sigma_a",),
                          params={"sigma_a": 0.03}, stderr={"sigma_a": 1e-3})
    p = tmp_path / "fitted_medium.toml"
    p.write_text(fitted_medium_toml(med, fit, experiment="fit_profile", model="dipole"))
    raw = tomllib.loads(p.read_text())
    assert raw["fit"]["success"] is False and raw["fit"]["adequate"] is False
    rc, out, err = _export([p, "--to", "pbrt", "--out", "-"], capsys)
    lines = err.strip().splitlines()
    assert rc == 0 and len(lines) == 2
    assert "did not succeed (nonlinear_max_steps_reached)" in lines[0]
    assert "not adequate" in lines[1] and "does not describe the data" in lines[1]
    assert "fit success: FALSE" in out and "fit adequate: FALSE" in out
    ok = SimpleNamespace(**{**vars(fit), "success": True, "message": "successful", "adequate": True})
    p.write_text(fitted_medium_toml(med, ok, experiment="fit_profile", model="dipole"))
    rc, out, err = _export([p, "--to", "mitsuba", "--out", "-"], capsys)
    assert rc == 0 and err == "" and "fit success: true" in out and "fit adequate: true" in out
    old = tmp_path / "old.toml"
    old.write_text(FITTED)
    rc, out, err = _export([old, "--to", "pbrt", "--out", "-"], capsys)
    assert rc == 0 and err == "" and "fit success: unknown" in out and "fit adequate: unknown" in out


def test_out_folder_and_file_modes(tmp_path, capsys):
    """Issue 29 item 7: ``--out DIR --overwrite`` is one line and exit 2 (no
    traceback); the written file has the umask's mode (not mkstemp's 0600)."""
    import os

    mat = _material(tmp_path)
    (tmp_path / "somewhere").mkdir()
    rc, _, err = _export([mat, "--to", "pbrt", "--out", tmp_path / "somewhere", "--overwrite"], capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "is a folder" in err
    old = os.umask(0o022)
    try:
        rc, _, _ = _export([mat, "--to", "pbrt", "--out", tmp_path / "m.pbrt"], capsys)
    finally:
        os.umask(old)
    assert rc == 0 and (tmp_path / "m.pbrt").stat().st_mode & 0o777 == 0o644
