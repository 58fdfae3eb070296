"""The on-disk cache of precomputed arrays (birefjax.array_cache): a hit
returns what the build returned, a changed key or a corrupt file rebuilds,
BIREFJAX_CACHE=0 writes nothing; the single-scattering kernel values through
it equal the direct computation."""

import numpy as np

from birefjax import array_cache as AC


def test_hit_miss_corrupt_and_off(tmp_path, monkeypatch):
    monkeypatch.setenv(AC.ENV_DIR, str(tmp_path))
    monkeypatch.delenv("BIREFJAX_CACHE", raising=False)
    calls = []

    def build(v=1.0):
        calls.append(v)
        return {"a": np.arange(5.0) * v, "n": np.asarray(3)}

    first = AC.cached_arrays("t", {"k": 1}, build)
    again = AC.cached_arrays("t", {"k": 1}, build)
    assert len(calls) == 1 and np.array_equal(first["a"], again["a"]) and int(again["n"]) == 3
    AC.cached_arrays("t", {"k": 2}, lambda: build(2.0))  # another key: built
    assert calls == [1.0, 2.0]
    files = sorted(tmp_path.glob("t-*.npz"))
    assert len(files) == 2 and not list(tmp_path.glob(".t-*"))  # no temp file left
    for f in files:
        f.write_bytes(b"not an npz")
    got = AC.cached_arrays("t", {"k": 1}, build)  # corrupt: rebuilt and rewritten
    assert calls == [1.0, 2.0, 1.0] and np.array_equal(got["a"], np.arange(5.0))
    assert AC.cached_arrays("t", {"k": 1}, build) is not None and len(calls) == 3
    monkeypatch.setenv("BIREFJAX_CACHE", "0")
    assert AC.array_cache_dir() is None
    AC.cached_arrays("t", {"k": 3}, build)
    assert len(list(tmp_path.glob("t-*.npz"))) == 2


def test_digests_follow_content():
    a = np.arange(4.0)
    assert AC.digest(a) == AC.digest(a.copy())
    assert AC.digest(a) != AC.digest(a.astype(np.float32)) != AC.digest(a[::-1].copy())
    assert AC.source_digest("birefjax.scatter.tables.single_part") != AC.source_digest("birefjax.scatter.tables.interp")
    assert len(AC.source_digest("birefjax.optics")) == 64  # a package: every file under it


def test_kernel_values_through_the_cache(tmp_path, monkeypatch):
    from birefjax.scatter.tables import single_part as SP

    monkeypatch.setenv(AC.ENV_DIR, str(tmp_path))
    monkeypatch.delenv("BIREFJAX_CACHE", raising=False)
    gs, es = np.array([0.0, 0.5]), np.array([1.0, 1.4])
    direct = SP.single_kernel_values(gs, es)
    for _ in range(2):  # built, then read
        got = SP.cached_kernel_values(gs, es)
        for x, y in zip(got, direct, strict=True):
            np.testing.assert_array_equal(x, y)
    assert len(list(tmp_path.glob("single-kernel-*.npz"))) == 1
