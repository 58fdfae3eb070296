"""A material TOML (a ``[medium]`` table) → a pbrt-v4 or Mitsuba 3 scene fragment.

Input: any TOML file with a ``[medium]`` table that builds a
:class:`birefjax.scene.MediumConfig` (what ``fit_profile`` writes as
``fitted_medium.toml``, or a render config); keys it does not give take the
``MediumConfig`` defaults, as they would in a birefjax render. Instead of
``sigma_s`` the table may give ``sigma_s_prime`` (σs′, reduced scattering); it
is converted with the table's ``g`` as

    σs = σs′ / (1 − g)

(the similarity relation, e.g. Jensen et al. 2001, "A practical model for
subsurface light transport", SIGGRAPH, §2). The fit's verdict, ``adequate``
and ``success`` (top level, in ``[fit]`` — where ``fitted_medium_toml`` writes
them — or in ``[medium]``): ``adequate = false`` (the fitted model did not
describe its data) or ``success = false`` (the solver did not converge, a
parameter stopped at a bound, or the Jacobian was singular) makes the export
warn and say why (``[fit].adequacy_note`` / ``[fit].message``); a missing flag
is "unknown".

What each format gets (channels are birefjax's R, G, B bands; one band is
written to all three):

- pbrt-v4 (``MakeNamedMaterial`` of type ``subsurface``; ``MakeNamedMedium`` of
  type ``homogeneous`` plus a ``dielectric`` boundary material): ``rgb
  sigma_a``/``rgb sigma_s`` in mm⁻¹, ``float scale`` = mm per scene unit,
  ``float g``, and the relative index ``float eta`` = n_o / n_outside (pbrt-v4
  takes one index per interface). Parameter names from pbrt-v4's
  ``SubsurfaceMaterial::Create`` and ``HomogeneousMedium::Create``
  (github.com/mmp/pbrt-v4, src/pbrt/materials.cpp, media.cpp).
- Mitsuba 3 (``<medium type="homogeneous">`` with a nested ``<phase
  type="hg">`` and a ``<bsdf type="dielectric">``): ``albedo`` = σs/(σs+σa),
  ``sigma_t`` = σt / max σt with σt = σa + σs (RGB values in [0, 1], as the
  plugin documentation asks of rgb values), ``scale`` = max σt × mm per scene
  unit, ``int_ior`` = n_o, ``ext_ior`` = n_outside (Mitsuba 3 plugin
  documentation, src/media/homogeneous.cpp, src/bsdfs/dielectric.cpp).

Neither format can express a uniaxial medium: Δn and the optic axis are
dropped (the medium is exported as isotropic with index n_o), said in the
output's comments and returned as a warning when Δn ≠ 0.
"""

import dataclasses
import re
from pathlib import Path

from .errors import InputError

__all__ = [
    "FORMATS",
    "SCENE_UNITS_MM",
    "ExportMaterial",
    "load_material",
    "to_pbrt",
    "to_mitsuba",
    "export_material",
]

FORMATS = {"pbrt": ".pbrt", "mitsuba": ".xml"}
SCENE_UNITS_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}  # millimetres per scene unit


@dataclasses.dataclass(frozen=True)
class ExportMaterial:
    """An RGB homogeneous medium ready for export (coefficients in mm⁻¹)."""

    sigma_a: tuple[float, float, float]
    sigma_s: tuple[float, float, float]
    g: float
    n_o: float
    delta_n: float
    optic_axis: tuple[float, float, float]
    n_outside: float
    adequate: bool | None  # None: the file does not say
    source: str = ""
    success: bool | None = None  # None: the file does not say
    why: str = ""  # the file's [fit].message (why it did not succeed)
    note: str = ""  # the file's [fit].adequacy_note (why it is not adequate)
    defaults: tuple[str, ...] = ()  # [medium] keys the file left to MediumConfig's defaults

    @property
    def sigma_t(self) -> tuple[float, float, float]:
        """Extinction σt = σa + σs per channel (mm⁻¹)."""
        return tuple(a + s for a, s in zip(self.sigma_a, self.sigma_s, strict=True))

    @property
    def albedo(self) -> tuple[float, float, float]:
        """Single-scattering albedo σs / σt per channel (0 where σt = 0)."""
        return tuple(s / t if t > 0 else 0.0 for s, t in zip(self.sigma_s, self.sigma_t, strict=True))

    @property
    def eta(self) -> float:
        """Relative index of the boundary, n_o / n_outside."""
        return self.n_o / self.n_outside

    def warnings(self) -> list[str]:
        """What the export cannot carry or should not be trusted for."""
        out = []
        if self.success is False:
            why = f" ({self.why})" if self.why else ""
            out.append(f"{self.source}: the fit did not succeed{why}; exporting its values anyway")
        if self.adequate is False:
            note = f": {self.note}" if self.note else ""
            out.append(f"{self.source}: the fit was not adequate (its model does not describe the data){note}; "
                       "exporting its values anyway")
        if self.delta_n != 0:
            out.append(f"{self.source}: delta_n = {self.delta_n:g} and the optic axis cannot be expressed in "
                       f"pbrt-v4 or Mitsuba 3; exported as isotropic with n = n_o = {self.n_o:g}")
        return out


def _rgb(values, key, path) -> tuple[float, float, float]:
    v = tuple(float(x) for x in values)
    if len(v) == 1:
        return v * 3
    if len(v) == 3:
        return v
    raise InputError(f"the export writes RGB: give 1 or 3 bands, got {len(v)}", path=path, key=key)


def _adequate(raw: dict, medium: dict, path, flag: str = "adequate"):
    """The file's ``adequate`` (or ``success``) flag: False if any place says
    false, None where none says."""
    where = [(flag, raw), (f"fit.{flag}", raw.get("fit")), (f"medium.{flag}", medium)]
    found = None
    for key, table in where:
        if isinstance(table, dict) and flag in table:
            value = table[flag]
            if not isinstance(value, bool):
                raise InputError(f"must be true or false, got {value!r}", path=path, key=key)
            found = value if found is None else (found and value)
    return found


def load_material(path) -> ExportMaterial:
    """Read the ``[medium]`` table of a TOML file (strictly: unknown keys,
    wrong types and unphysical values raise a one-line :class:`InputError`)."""
    from .config import build, read_toml
    from .scene import MediumConfig

    path = Path(path)
    if not path.is_file():
        raise InputError("material file not found" if not path.exists() else "not a file", path=path)
    raw = read_toml(path)
    medium = raw.get("medium")
    if not isinstance(medium, dict):
        raise InputError("no [medium] table (expected the material TOML that fit_profile writes)", path=path,
                         key="medium")
    adequate = _adequate(raw, medium, path)
    success = _adequate(raw, medium, path, "success")
    fit = raw.get("fit") if isinstance(raw.get("fit"), dict) else {}
    text = lambda k: " ".join(fit[k].split()) if isinstance(fit.get(k), str) else ""
    table = {k: v for k, v in medium.items() if k not in ("adequate", "success")}
    if "sigma_s_prime" in table:
        if "sigma_s" in table:
            raise InputError("give sigma_s or sigma_s_prime, not both", path=path, key="medium.sigma_s_prime")
        g = table.get("g", 0.0)
        if not isinstance(g, (int, float)) or isinstance(g, bool) or not abs(g) < 1:
            raise InputError(f"must be a number with |g| < 1 to convert sigma_s_prime, got {g!r}", path=path,
                             key="medium.g")
        ssp = table.pop("sigma_s_prime")
        ssp = ssp if isinstance(ssp, list) else [ssp]
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in ssp):
            raise InputError(f"must be a number or a list of numbers, got {ssp!r}", path=path,
                             key="medium.sigma_s_prime")
        table["sigma_s"] = [x / (1.0 - g) for x in ssp]
    mc = build(MediumConfig, table, path=path, prefix="medium")
    return ExportMaterial(
        sigma_a=_rgb(mc.sigma_a, "medium.sigma_a", path),
        sigma_s=_rgb(mc.sigma_s, "medium.sigma_s", path),
        g=float(mc.g), n_o=float(mc.n_o), delta_n=float(mc.delta_n),
        optic_axis=tuple(float(x) for x in mc.optic_axis), n_outside=float(mc.n_outside),
        adequate=adequate, source=str(path), success=success,
        why=text("message") if success is False else "", note=text("adequacy_note") if adequate is False else "",
        defaults=tuple(f.name for f in dataclasses.fields(MediumConfig) if f.name not in table),
    )


def _num(x: float) -> str:
    return f"{x:.9g}"


def _scale(scene_unit: str) -> float:
    if scene_unit not in SCENE_UNITS_MM:
        raise InputError(f"unknown scene unit {scene_unit!r}; one of {', '.join(SCENE_UNITS_MM)}", key="scene_unit")
    return SCENE_UNITS_MM[scene_unit]


def _summary(m: ExportMaterial, scene_unit: str, fmt: str) -> list[str]:
    """Comment lines shared by both formats (no leading comment marker)."""
    adequate = {True: "true", False: "FALSE (the fitted model does not describe its data)",
                None: "unknown (the file has no `adequate` flag)"}[m.adequate]
    success = {True: "true", False: f"FALSE (the fit did not succeed{': ' + m.why if m.why else ''})",
               None: "unknown (the file has no `success` flag)"}[m.success]
    lines = [
        f"birefjax material export ({fmt}) of {m.source}",
        f"fit adequate: {adequate}",
        f"fit success: {success}",
        "birefjax units: mm^-1 for sigma_a, sigma_s; channels R, G, B = birefjax's RGB bands",
        f"scene unit: 1 {scene_unit} = {_num(SCENE_UNITS_MM[scene_unit])} mm; per-scene-unit coefficients = "
        f"mm^-1 values x {_num(SCENE_UNITS_MM[scene_unit])} (through the format's `scale`)",
        f"sigma_a [mm^-1] = {', '.join(map(_num, m.sigma_a))}",
        f"sigma_s [mm^-1] = {', '.join(map(_num, m.sigma_s))}  (sigma_s' = sigma_s (1 - g) = "
        f"{', '.join(_num(s * (1 - m.g)) for s in m.sigma_s)})",
        f"g = {_num(m.g)} (Henyey-Greenstein); n_o = {_num(m.n_o)}, n_outside = {_num(m.n_outside)}",
    ]
    if m.defaults:
        lines.append(f"not in the file (birefjax defaults used): {', '.join(m.defaults)}")
    if m.delta_n != 0:
        lines.append(f"NOT EXPORTED: delta_n = {_num(m.delta_n)} (n_e = {_num(m.n_o + m.delta_n)}) and optic axis "
                     f"({', '.join(map(_num, m.optic_axis))}): {fmt} has no uniaxial medium; isotropic with n = n_o")
    else:
        lines.append("delta_n = 0: isotropic, nothing is lost")
    return lines


def _check_name(name: str) -> str:
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
        raise InputError(f"must be letters, digits and _ (not starting with a digit), got {name!r}", key="name")
    return name


def to_pbrt(m: ExportMaterial, *, scene_unit: str = "mm", name: str = "birefjax") -> str:
    """pbrt-v4 scene text: a ``subsurface`` named material, a ``homogeneous``
    named medium and a ``dielectric`` boundary material for it."""
    scale = _scale(scene_unit)
    name = _check_name(name)

    def rgb(v):
        return "[ " + " ".join(map(_num, v)) + " ]"

    coefficients = (f'    "rgb sigma_a" {rgb(m.sigma_a)}\n    "rgb sigma_s" {rgb(m.sigma_s)}\n'
                    f'    "float scale" [ {_num(scale)} ]\n    "float g" [ {_num(m.g)} ]')
    head = "\n".join("# " + s for s in _summary(m, scene_unit, "pbrt-v4"))
    return f"""{head}
# pbrt-v4 takes one relative index per interface: eta = n_o / n_outside = {_num(m.eta)}
# use:  NamedMaterial "{name}_subsurface"                      (BSSRDF surface), or
#       MediumInterface "{name}_medium" ""  NamedMaterial "{name}_boundary"   (volumetric path tracing)

MakeNamedMaterial "{name}_subsurface"
    "string type" [ "subsurface" ]
{coefficients}
    "float eta" [ {_num(m.eta)} ]

MakeNamedMedium "{name}_medium"
    "string type" [ "homogeneous" ]
{coefficients}

MakeNamedMaterial "{name}_boundary"
    "string type" [ "dielectric" ]
    "float eta" [ {_num(m.eta)} ]
"""


def _xml_comment(text: str) -> str:
    return text.replace("--", "- -")


def to_mitsuba(m: ExportMaterial, *, scene_unit: str = "mm", name: str = "birefjax") -> str:
    """Mitsuba 3 scene XML: a ``homogeneous`` medium with an ``hg`` phase
    function and a ``dielectric`` boundary BSDF (a ``<scene>`` that a scene
    can ``<include>``)."""
    unit = _scale(scene_unit)
    name = _check_name(name)
    sigma_t = m.sigma_t
    peak = max(sigma_t)
    norm = tuple(t / peak for t in sigma_t) if peak > 0 else (0.0, 0.0, 0.0)
    scale = peak * unit if peak > 0 else unit

    def rgb(v):
        return ", ".join(map(_num, v))

    head = "\n".join("    " + _xml_comment(s) for s in _summary(m, scene_unit, "Mitsuba 3"))
    return f"""<?xml version="1.0" encoding="utf-8"?>
<!--
{head}
    sigma_t [mm^-1] = sigma_a + sigma_s = {rgb(sigma_t)}; written as sigma_t / max = {rgb(norm)}
    with scale = max sigma_t x mm per scene unit = {_num(scale)}; albedo = sigma_s / sigma_t
    int_ior = n_o, ext_ior = n_outside
    use: <include filename="this file"/> and, in a shape,
         <ref id="{name}_boundary"/> <ref name="interior" id="{name}_medium"/>
-->
<scene version="3.0.0">
    <medium type="homogeneous" id="{name}_medium">
        <rgb name="albedo" value="{rgb(m.albedo)}"/>
        <rgb name="sigma_t" value="{rgb(norm)}"/>
        <float name="scale" value="{_num(scale)}"/>
        <phase type="hg">
            <float name="g" value="{_num(m.g)}"/>
        </phase>
    </medium>
    <bsdf type="dielectric" id="{name}_boundary">
        <float name="int_ior" value="{_num(m.n_o)}"/>
        <float name="ext_ior" value="{_num(m.n_outside)}"/>
    </bsdf>
</scene>
"""


def export_material(path, to: str, *, out=None, scene_unit: str = "mm", name: str | None = None,
                    overwrite: bool = False) -> tuple[str, Path | None, list[str]]:
    """Convert the material TOML ``path`` to format ``to`` (``pbrt`` or
    ``mitsuba``). Writes ``out`` atomically (default: ``path`` with the
    format's suffix; ``"-"``: nothing written) and refuses an existing file
    unless ``overwrite``. Returns ``(text, written path or None, warnings)``."""
    from .io import atomic_write_text

    if to not in FORMATS:
        raise InputError(f"unknown format {to!r}; one of {', '.join(FORMATS)}", key="to")
    _scale(scene_unit)
    path = Path(path)
    if name is None:
        name = re.sub(r"\W", "_", path.stem, flags=re.ASCII) or "birefjax"
        name = name if not name[0].isdigit() else "m_" + name
    _check_name(name)
    target = None if out == "-" else Path(out) if out is not None else path.with_suffix(FORMATS[to])
    if target is not None and target.resolve() == path.resolve():
        raise InputError("is the material file itself; give another --out", path=target)
    if target is not None and target.is_dir():
        raise InputError("is a folder; give a file name to --out", path=target)
    if target is not None and target.exists() and not overwrite:
        raise InputError("exists; pass --overwrite to replace it", path=target)
    material = load_material(path)
    text = (to_pbrt if to == "pbrt" else to_mitsuba)(material, scene_unit=scene_unit, name=name)
    if target is not None:
        atomic_write_text(target, text)
    return text, target, material.warnings()

