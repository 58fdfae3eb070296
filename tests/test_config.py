"""Strict config loader: types, ranges, unknown keys, hashing, TOML round trip."""

import dataclasses
import tomllib
from typing import Literal

import pytest

from birefjax.config import (
    ExperimentConfig,
    apply_overrides,
    build,
    config_hash,
    dumps_toml,
    param,
    section,
)
from birefjax.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class Inner:
    """An inner table."""

    sigma_a: float = param(0.1, doc="absorption", unit="mm^-1", ge=0)
    g: float = param(0.0, doc="HG g", abs_lt=1)
    axis: tuple[float, float, float] = param((0.0, 0.0, 1.0), doc="optic axis", unit_vector=True)
    bands: tuple[float, ...] = param((1.0,), doc="per band", gt=0, nonempty=True)
    n: int = param(4, doc="a count", ge=1)
    mode: Literal["a", "b"] = param("a", doc="a choice")


@dataclasses.dataclass(frozen=True)
class Top(ExperimentConfig):
    inner: Inner = section(Inner)


def _build(raw):
    return build(Top, {"experiment": "t", **raw}, path="f.toml")


@pytest.mark.parametrize(
    "raw, key, words",
    [
        ({"inner": {"sigma_a": -1.0}}, "inner.sigma_a", ">= 0"),
        ({"inner": {"g": 1.0}}, "inner.g", "|x| < 1"),
        ({"inner": {"axis": [0.0, 0.0, 0.0]}}, "inner.axis", "non-zero"),
        ({"inner": {"axis": [0.0, 0.5, 0.5]}}, "inner.axis", "unit vector"),
        ({"inner": {"bands": [1.0, -2.0]}}, "inner.bands[1]", "> 0"),
        ({"inner": {"bands": []}}, "inner.bands", "empty"),
        ({"inner": {"n": 2.5}}, "inner.n", "integer"),
        ({"inner": {"n": True}}, "inner.n", "integer"),
        ({"inner": {"sigma_a": "big"}}, "inner.sigma_a", "number"),
        ({"inner": {"mode": "c"}}, "inner.mode", "one of"),
        ({"inner": {"sigmaa": 1.0}}, "inner.sigmaa", "unknown key"),
        ({"precision": "float16"}, "precision", "one of"),
        ({"inner": 3}, "inner", "table"),
        ({"inner": {"sigma_a": float("nan")}}, "inner.sigma_a", "finite"),
    ],
)
def test_rejections_name_the_key_and_file(raw, key, words):
    with pytest.raises(ConfigError) as e:
        _build(raw)
    msg = str(e.value)
    assert msg.startswith("f.toml: ") and f": {key}: " in msg and words in msg
    assert "\n" not in msg


def test_required_key():
    with pytest.raises(ConfigError, match="experiment: required"):
        build(Top, {})


def test_int_promotes_to_float_and_hash_roundtrip():
    cfg = _build({"inner": {"sigma_a": 1, "bands": [1, 2.5]}})
    assert cfg.inner.sigma_a == 1.0 and isinstance(cfg.inner.sigma_a, float)
    again = build(Top, tomllib.loads(dumps_toml(cfg)))
    assert again == cfg and config_hash(again) == config_hash(cfg)
    assert config_hash(_build({"inner": {"sigma_a": 2}})) != config_hash(cfg)


def test_overrides_nested():
    raw = apply_overrides({"a": {"b": 1}}, ["a.b=2", "a.c=[1, 2]", "d.e='s'", "f=word"])
    assert raw == {"a": {"b": 2, "c": [1, 2]}, "d": {"e": "s"}, "f": "word"}


# ---- files: config text and the input files a config names (issue 17) ----

from birefjax.config import check_files, is_file_key, read_toml  # noqa: E402


@pytest.mark.parametrize(
    "content, words",
    [
        (b"experiment = \"hello\"\n\xff\xfe\x00binary", "not UTF-8 text (byte 0xff at offset 21)"),
        (bytes(range(256)), "not UTF-8 text (byte 0x80 at offset 128)"),
        (b"experiment = \n", "not valid TOML"),
    ],
)
def test_unreadable_config_text_is_one_line_naming_the_file(tmp_path, content, words):
    p = tmp_path / "c.toml"
    p.write_bytes(content)
    with pytest.raises(ConfigError) as e:
        read_toml(p)
    msg = str(e.value)
    assert msg.startswith(f"{p}: ") and words in msg and "\n" not in msg


def test_missing_or_folder_config(tmp_path):
    with pytest.raises(ConfigError, match="config file not found"):
        read_toml(tmp_path / "none.toml")
    with pytest.raises(ConfigError, match="not a file"):
        read_toml(tmp_path)


def test_huge_integer_into_float_field():
    with pytest.raises(ConfigError, match="inner.sigma_a: number too large"):
        _build({"inner": {"sigma_a": 10**400}})


@dataclasses.dataclass(frozen=True)
class Files:
    """Input files."""

    mesh: str = param("", doc="a mesh (by name)")
    spot_image: str = param("", doc="an image (by name suffix)")
    data: tuple[str, ...] = param((), doc="declared file list", file=True)
    path_like: str = param("", doc="not a file: the convention is a whole name or an '_<name>' suffix")
    profile: str = param("dipole", doc="a registry name, not a file")
    table: str = param("", doc="declared not a file", file=False)


@dataclasses.dataclass(frozen=True)
class WithFiles(ExperimentConfig):
    files: Files = section(Files)


def test_file_key_convention():
    assert is_file_key("path") and is_file_key("mesh") and is_file_key("dark_image") and is_file_key("sub_config")
    assert not is_file_key("profile") and not is_file_key("path_like") and not is_file_key("filename")
    assert is_file_key("x", {"file": True}) and not is_file_key("path", {"file": False})


def test_check_files_names_key_and_file(tmp_path):
    cfgfile = tmp_path / "c.toml"
    (tmp_path / "m.obj").write_text("v 0 0 0\n")
    (tmp_path / "a.bin").write_bytes(b"\x00")
    ok = build(WithFiles, {"experiment": "t", "files": {"mesh": "m.obj", "data": ["a.bin", str(tmp_path / "m.obj")],
                                                         "table": "not-there"}})
    assert check_files(ok, cfgfile) == [tmp_path / "m.obj", tmp_path / "a.bin", tmp_path / "m.obj"]
    for files, key, words in [
        ({"mesh": "gone.obj"}, "files.mesh", "file not found"),
        ({"spot_image": "."}, "files.spot_image", "not a file"),
        ({"data": ["a.bin", "b.bin"]}, "files.data[1]", "file not found"),
    ]:
        bad = build(WithFiles, {"experiment": "t", "files": files})
        with pytest.raises(ConfigError) as e:
            check_files(bad, cfgfile)
        msg = str(e.value)
        assert msg.startswith(f"{cfgfile}: {key}: ") and words in msg and "\n" not in msg
    # a named .toml (a sub-config) must itself be readable text
    (tmp_path / "sub.toml").write_bytes(b"\xff")

    @dataclasses.dataclass(frozen=True)
    class Sub(ExperimentConfig):
        config: str = param("", doc="sub-config")

    with pytest.raises(ConfigError, match="config: .*sub.toml is not UTF-8 text"):
        check_files(build(Sub, {"experiment": "t", "config": "sub.toml"}), cfgfile)
    (tmp_path / "sub.toml").write_text("a = [\n")
    with pytest.raises(ConfigError, match="sub.toml: not valid TOML"):
        check_files(build(Sub, {"experiment": "t", "config": "sub.toml"}), cfgfile)


def _real_files(d):
    """Files written by their formats' own writers (numpy, OpenEXR, a PNG
    encoder, trimesh): the signature check must accept every one."""
    import numpy as np
    import OpenEXR
    import trimesh

    from birefjax.io import write_png

    np.save(d / "a.npy", np.zeros(3))
    np.savez(d / "a.npz", r=np.zeros(3))
    with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION}, {"Y": np.zeros((2, 2), np.float32)}) as f:
        f.write(str(d / "a.exr"))
    write_png(d / "a.png", np.zeros((2, 2, 3), np.float32))
    box = trimesh.creation.box()
    box.export(d / "a.stl")  # binary STL
    box.export(d / "b.stl", file_type="stl_ascii")
    box.export(d / "a.ply")
    box.export(d / "a.obj")
    (d / "a.csv").write_text("r_mm,R_per_mm2\n0.1,1.5\n")
    return sorted(p for p in d.iterdir())


def test_file_content_signatures(tmp_path):
    from birefjax.config import check_file_content

    good = tmp_path / "good"
    good.mkdir()
    files = _real_files(good)
    assert len(files) == 9
    for p in files:
        assert check_file_content(p) is None, p
    bad = tmp_path / "bad"
    bad.mkdir()
    junk = bytes(range(128, 256)) * 3
    for p in files:
        q = bad / p.name
        q.write_bytes(junk)
        assert check_file_content(q) is not None, q
        q.write_bytes(b"")
        assert check_file_content(q) == "is empty"
    q = bad / "short.stl"
    q.write_bytes((good / "a.stl").read_bytes()[:-1])
    assert "binary STL" in check_file_content(q)
    q = bad / "nul.obj"
    q.write_bytes(b"v 0 0 0\x00\n")
    assert "NUL" in check_file_content(q)
