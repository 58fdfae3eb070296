"""Strict TOML configs → nested frozen dataclasses.

An experiment declares its schema as frozen dataclasses whose fields are made
with :func:`param` (a doc string, a unit, and optional range checks). The
loader rejects unknown keys, wrong types and out-of-range values with a
:class:`~birefjax.errors.ConfigError` naming the file and the dotted key path.
``--set a.b=VALUE`` overrides are parsed as TOML values.

This module imports only the standard library and :mod:`birefjax.errors`
(itself standard library only), so it runs before JAX starts.

Schema conventions: lengths in mm, coefficients in mm⁻¹, angles in degrees
where the name ends in ``_deg``, wavelengths in nm.
"""

import copy
import dataclasses
import hashlib
import json
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Literal

from .errors import ConfigError

MISSING = dataclasses.MISSING


def param(
    default=MISSING,
    *,
    doc: str,
    unit: str | None = None,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    abs_lt: float | None = None,
    unit_vector: bool = False,
    nonempty: bool = False,
    file: bool | None = None,
    factory=None,
):
    """A config field with documentation, unit and range checks.

    ``ge/gt/le/lt`` bound every number in the value (scalars and arrays);
    ``abs_lt`` bounds ``|x|`` (e.g. the HG ``g``); ``unit_vector`` requires a
    3-vector of (close to) unit length. ``file=True`` declares a string (or
    tuple of strings) that names an input file relative to the config (checked
    to exist and be readable before a run, see :func:`check_files`);
    ``file=False`` declares that it does not, whatever its name; ``None``
    (default) follows the naming convention of :func:`is_file_key`.
    """
    meta = dict(
        doc=doc,
        unit=unit,
        ge=ge,
        gt=gt,
        le=le,
        lt=lt,
        abs_lt=abs_lt,
        unit_vector=unit_vector,
        nonempty=nonempty,
        file=file,
    )
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    if isinstance(default, dict | list):
        raise TypeError("use factory= for mutable defaults")
    return dataclasses.field(default=default, metadata=meta)


def section(cls):
    """A nested section with all-default fields (``factory=cls``)."""
    return dataclasses.field(default_factory=cls, metadata=dict(doc=cls.__doc__ or ""))


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp))


def _fail(path, key, msg):
    raise ConfigError(msg, path=path, key=key or "<top>")


def _check_number(x, meta, path, key):
    if isinstance(x, float) and not math.isfinite(x):
        _fail(path, key, f"must be finite, got {x}")
    ge, gt, le, lt, abs_lt = (meta.get(k) for k in ("ge", "gt", "le", "lt", "abs_lt"))
    if ge is not None and not x >= ge:
        _fail(path, key, f"must be >= {ge}, got {x}")
    if gt is not None and not x > gt:
        _fail(path, key, f"must be > {gt}, got {x}")
    if le is not None and not x <= le:
        _fail(path, key, f"must be <= {le}, got {x}")
    if lt is not None and not x < lt:
        _fail(path, key, f"must be < {lt}, got {x}")
    if abs_lt is not None and not abs(x) < abs_lt:
        _fail(path, key, f"must satisfy |x| < {abs_lt}, got {x}")


def _convert(value, tp, meta, path, key):
    """Convert a TOML value to ``tp`` (recursively), checking ranges."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(value, a, meta, path, key)
            except ConfigError as e:
                errors.append(str(e))
        _fail(path, key, f"expected {' or '.join(_type_name(a) for a in args)}, got {value!r}")
    if origin is Literal:
        if value not in args:
            _fail(path, key, f"must be one of {list(args)}, got {value!r}")
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            _fail(path, key, f"expected a table [{key}], got {value!r}")
        return build(tp, value, path=path, prefix=key)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            _fail(path, key, f"expected an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            out = tuple(_convert(v, args[0], meta, path, f"{key}[{i}]") for i, v in enumerate(value))
        else:
            if len(value) != len(args):
                _fail(path, key, f"expected {len(args)} elements, got {len(value)}")
            out = tuple(
                _convert(v, a, meta, path, f"{key}[{i}]")
                for i, (v, a) in enumerate(zip(value, args, strict=True))
            )
        if meta.get("nonempty") and not out:
            _fail(path, key, "must not be empty")
        if meta.get("unit_vector"):
            n = math.sqrt(sum(float(c) ** 2 for c in out))
            if len(out) != 3 or n == 0:
                _fail(path, key, "must be a non-zero 3-vector")
            if abs(n - 1) > 1e-6:
                _fail(path, key, f"must be a unit vector, got length {n:.6g}")
        return out
    if origin is dict:
        if not isinstance(value, dict):
            _fail(path, key, f"expected a table, got {value!r}")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            _fail(path, key, f"expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            _fail(path, key, f"expected an integer, got {value!r}")
        _check_number(value, meta, path, key)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            _fail(path, key, f"expected a number, got {value!r}")
        try:
            value = float(value)
        except OverflowError:
            _fail(path, key, f"number too large for a float, got {value}")
        _check_number(value, meta, path, key)
        return value
    if tp is str:
        if not isinstance(value, str):
            _fail(path, key, f"expected a string, got {value!r}")
        if meta.get("nonempty") and not value:
            _fail(path, key, "must not be empty")
        return value
    raise TypeError(f"unsupported config type {tp!r} at {key}")


def build(cls, raw: dict, *, path=None, prefix: str = ""):
    """Build dataclass ``cls`` from a raw TOML dict, strictly."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(raw) - set(fields))
    if unknown:
        k = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
        close = [n for n in fields if _similar(n, unknown[0])]
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        _fail(path, k, f"unknown key{hint}; allowed: {', '.join(sorted(fields))}")
    kwargs = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name in raw:
            kwargs[name] = _convert(raw[name], hints[name], dict(f.metadata), path, key)
        elif f.default is MISSING and f.default_factory is MISSING:
            _fail(path, key, "required key is missing")
    try:
        obj = cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as e:
        _fail(path, prefix, str(e))
    check = getattr(obj, "validate", None)
    if callable(check):
        try:
            problem = check()
        except ConfigError:
            raise
        except (TypeError, ValueError, ArithmeticError) as e:
            _fail(path, prefix, f"invalid combination of values ({e})")
        if problem:
            sub, msg = problem
            _fail(path, f"{prefix}.{sub}" if prefix else sub, msg)
    return obj


def _similar(a: str, b: str) -> bool:
    import difflib

    return difflib.SequenceMatcher(None, a, b).ratio() > 0.75


@dataclasses.dataclass(frozen=True)
class RunSection:
    """Devices and hosts of a run (birefjax.parallel; README "Devices and hosts")."""

    devices: int = param(0, doc="devices the batched stages split their batch over (0: all local devices of the default backend)", ge=0)
    distributed: bool = param(False, doc="multi-host run: call jax.distributed.initialize before JAX starts (also on when BIREFJAX_COORDINATOR is set)")
    coordinator: str = param("", doc="host:port of process 0 (empty: BIREFJAX_COORDINATOR, or found by jax on a known cluster)")
    num_processes: int = param(0, doc="processes in the run (0: BIREFJAX_NUM_PROCESSES, or found by jax)", ge=0)
    process_id: int = param(-1, doc="this process's index (-1: BIREFJAX_PROCESS_ID, or found by jax)", ge=-1)


# [run] keys that do not change results (left out of config_hash); the whole
# section is left out while ``devices`` is 0, so older run folders keep their names.
RUN_NOT_HASHED = ("distributed", "coordinator", "num_processes", "process_id")


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """Top-level keys every config has; experiments subclass this."""

    experiment: str = param(doc="name of the experiment: experiments/<name>.py")
    seed: int = param(0, doc="integer seed of every PRNG stream", ge=0)
    precision: Literal["float32", "float64"] = param(
        "float32", doc="float32 (default) or float64 (switches jax x64 at start-up)"
    )
    description: str = param("", doc="free text, kept in the run record")
    cache: bool = param(
        True,
        doc="reuse compiled XLA programs across runs (persistent compilation cache, "
        "see `birefjax cache info`); false = compile afresh. Not part of the config hash",
    )
    run: RunSection = section(RunSection)


# Top-level keys that do not change a run's results: left out of config_hash.
NOT_HASHED = ("cache",)


def parse_override(item: str):
    """``"a.b=VALUE"`` → (["a", "b"], value) with VALUE parsed as TOML."""
    if "=" not in item:
        raise ConfigError(f"--set expects KEY=VALUE, got {item!r}", key="--set")
    key, text = item.split("=", 1)
    key = key.strip()
    if not key or any(not part.strip() for part in key.split(".")):
        raise ConfigError(f"--set expects KEY=VALUE with a dotted key (e.g. render.width=64), got {item!r}", key="--set")
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        # Bare words are taken as strings (``--set render.model=dipole``).
        value = text
    return key.split("."), value


def apply_overrides(raw: dict, overrides) -> dict:
    """Return a copy of ``raw`` with dotted-key overrides applied."""
    raw = copy.deepcopy(raw)
    for item in overrides:
        if isinstance(item, str):
            parts, value = parse_override(item)
        else:
            parts, value = item
        node = raw
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError("cannot set a key inside a non-table", key=".".join(parts))
        node[parts[-1]] = value
    return raw


def read_toml(path) -> dict:
    """Read a TOML file; a missing, unreadable, non-UTF-8 or malformed file
    raises a one-line :class:`ConfigError` naming it."""
    path = Path(path)
    if not path.exists():
        raise ConfigError("config file not found", path=path)
    if not path.is_file():
        raise ConfigError("not a file", path=path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ConfigError(f"cannot read ({e.strerror or e})", path=path) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(
            f"not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start}); a config is a TOML text file",
            path=path,
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        msg = " ".join(str(e).split())
        raise ConfigError(f"not valid TOML ({msg})", path=path) from None


def to_dict(cfg) -> dict:
    """Dataclass → plain dict (tuples as lists, None values dropped for TOML)."""

    def conv(x):
        if dataclasses.is_dataclass(x):
            return {f.name: conv(getattr(x, f.name)) for f in dataclasses.fields(x) if getattr(x, f.name) is not None}
        if isinstance(x, tuple | list):
            return [conv(v) for v in x]
        if isinstance(x, dict):
            return {k: conv(v) for k, v in x.items()}
        return x

    return conv(cfg)


def config_hash(cfg) -> str:
    """sha256 of the resolved config's canonical JSON (without the
    :data:`NOT_HASHED` keys, which do not change results)."""
    d = {k: v for k, v in to_dict(cfg).items() if k not in NOT_HASHED}
    run = {k: v for k, v in d.pop("run", {}).items() if k not in RUN_NOT_HASHED}
    if run.get("devices", 0):
        d["run"] = run
    blob = json.dumps(d, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def dumps_toml(cfg) -> str:
    import tomli_w

    return tomli_w.dumps(to_dict(cfg))


def describe(cls, prefix: str = "") -> list[str]:
    """Human-readable schema lines: ``key (type, unit): doc [default]``."""
    lines = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key = f"{prefix}.{f.name}" if prefix else f.name
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            lines.append(f"[{key}]  {(tp.__doc__ or '').strip().splitlines()[0] if tp.__doc__ else ''}")
            lines.extend(describe(tp, key))
            continue
        meta = f.metadata
        unit = f", {meta['unit']}" if meta.get("unit") else ""
        default = f.default if f.default is not MISSING else ("<required>" if f.default_factory is MISSING else f.default_factory())
        lines.append(f"  {key} ({_type_name(tp)}{unit}): {meta.get('doc', '')} [default {default!r}]")
    return lines


# Naming convention for input-file keys (used where a field does not declare
# ``param(file=...)``): a string field named one of FILE_KEY_NAMES or ending
# in "_" + one of them names a file, relative to the config's folder; the
# empty string means "none".
FILE_KEY_NAMES = ("path", "file", "mesh", "config", "image", "table")


def is_file_key(name: str, meta=None) -> bool:
    """Whether field ``name`` (with its ``param`` metadata) names an input file."""
    declared = (meta or {}).get("file")
    if declared is not None:
        return bool(declared)
    return name in FILE_KEY_NAMES or any(name.endswith("_" + n) for n in FILE_KEY_NAMES)


def walk_fields(cfg, prefix: str = ""):
    """Every field of a built config, nested sections included (a section
    before its fields): ``(dotted key, dataclasses.Field, value)``."""
    for f in dataclasses.fields(cfg):
        key = f"{prefix}.{f.name}" if prefix else f.name
        v = getattr(cfg, f.name)
        yield key, f, v
        if dataclasses.is_dataclass(v):
            yield from walk_fields(v, key)


def named_files(cfg, prefix: str = "") -> list[tuple[str, str]]:
    """``[(dotted key, file name)]`` of every non-empty input-file value in a
    built config (see :func:`is_file_key`)."""
    out = []
    for f in dataclasses.fields(cfg):
        key = f"{prefix}.{f.name}" if prefix else f.name
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            out.extend(named_files(v, key))
        elif is_file_key(f.name, f.metadata):
            if isinstance(v, str) and v:
                out.append((key, v))
            elif isinstance(v, tuple):
                out.extend((f"{key}[{i}]", x) for i, x in enumerate(v) if isinstance(x, str) and x)
    return out


# What a data file must start with, by suffix (the formats' own signatures:
# NumPy .npy/.npz format docs, OpenEXR file layout (magic 20000630), PNG
# spec §5.2, TIFF 6.0 §2, PLY header, zip local/empty headers).
FILE_SIGNATURES = {
    ".npy": ("NumPy array", (b"\x93NUMPY",)),
    ".npz": ("NumPy .npz (zip)", (b"PK\x03\x04", b"PK\x05\x06")),
    ".exr": ("OpenEXR", (b"\x76\x2f\x31\x01",)),
    ".png": ("PNG", (b"\x89PNG\r\n\x1a\n",)),
    ".tif": ("TIFF", (b"II*\x00", b"MM\x00*")),
    ".tiff": ("TIFF", (b"II*\x00", b"MM\x00*")),
    ".ply": ("PLY", (b"ply",)),
}
# Text formats: the start of the file must be UTF-8 text.
TEXT_SUFFIXES = (".obj", ".mtl", ".csv", ".txt", ".json", ".toml", ".off")
_PROBE_BYTES = 1 << 16


def check_file_content(p: Path) -> str | None:
    """A cheap look at a data file's first bytes by its suffix (no parsing
    library, at most 64 KiB read): the format's signature for binary formats
    (:data:`FILE_SIGNATURES`), UTF-8 text for text formats, the size rule of
    a binary STL. Returns what is wrong, or ``None``."""
    import codecs
    import struct

    size = p.stat().st_size
    if size == 0:
        return "is empty"
    with open(p, "rb") as fh:
        head = fh.read(_PROBE_BYTES)
    suffix = p.suffix.lower()
    if suffix in FILE_SIGNATURES:
        kind, sigs = FILE_SIGNATURES[suffix]
        if not head.startswith(sigs):
            return f"is not a {kind} file (starts with {head[:8]!r})"
    text = suffix in TEXT_SUFFIXES or (suffix == ".stl" and head.startswith(b"solid") and b"facet" in head)
    if text:
        try:
            codecs.getincrementaldecoder("utf-8")().decode(head, final=size <= _PROBE_BYTES)
        except UnicodeDecodeError as e:
            return f"is not UTF-8 text (byte 0x{head[e.start]:02x} at offset {e.start})"
        if b"\x00" in head:
            return "is not text (holds NUL bytes)"
    elif suffix == ".stl":
        if size < 84:
            return f"is not an STL file ({size} bytes, a binary STL has at least 84)"
        (n,) = struct.unpack("<I", head[80:84])
        if size != 84 + 50 * n:
            return f"is not a binary STL file ({n} triangles need {84 + 50 * n} bytes, it has {size})"
    return None


def check_files(cfg, config_path=None) -> list[Path]:
    """Check that every input file a config names exists, is a readable
    file and looks like its format (:func:`check_file_content`; a ``.toml``
    one must also parse as a config file); relative names are relative to
    ``config_path``'s folder. Raises a one-line :class:`ConfigError` naming
    the config, the key and the file; returns the files checked."""
    base = Path(config_path).resolve().parent if config_path is not None else Path.cwd()
    checked = []
    for key, name in named_files(cfg):
        p = Path(name).expanduser()
        p = p if p.is_absolute() else base / p
        if not p.exists():
            _fail(config_path, key, f"file not found: {p}")
        if not p.is_file():
            _fail(config_path, key, f"not a file: {p}")
        try:
            problem = check_file_content(p)
        except OSError as e:
            _fail(config_path, key, f"cannot read {p} ({e.strerror or e})")
        if problem:
            _fail(config_path, key, f"{p} {problem}")
        if p.suffix == ".toml":
            read_toml(p)
        checked.append(p)
    return checked
