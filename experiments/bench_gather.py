"""Benchmark: the multiple-scattering gather Σ_j w_j Rd(|x_i − x_j|) in pairs/s.

Run: ``birefjax run configs/bench_gather.toml`` (``--smoke`` for CI).

The profile is the classical dipole of Jensen et al. 2001. Rows, float32 and
float64, all on the same points in the same run (ratios are what count on
a shared machine):

- ``numpy``: the textbook formula with NumPy, in row blocks;
- ``C/OpenMP``: ``experiments/_gather_baseline.c``, the same formula as a
  hand-written loop, ``gcc -O3 -march=native -ffast-math -fopenmp`` on all
  cores (the issue's baseline), and again with ``-mprefer-vector-width=256``;
- ``gather_dipole``: ``birefjax.render.gather_dipole``, exactly as the cup
  renderer calls it (per-sample η, 16 queries × whole sample rows, compiled
  with ``gather_compiler_options()``, i.e. XLA:CPU's YNNPACK fusion off
  for that program), and the same call under the default options;
- ``gather+textbook``: ``birefjax.render.gather`` with a user-written
  jnp profile of r (constants precomputed) at several chunkings;
- ``gather+dipole_profile``: the generic gather with the library's
  ``birefjax.scatter.dipole_profile`` (per-pair constants and guards);
- ``naive``: broadcasting ``(N,1,3) − (1,M,3)``, norm, profile, sum.

Compile time is reported apart from the best-of-``repeat`` run time; every
row carries its max relative error against NumPy float64.
"""

import dataclasses
import math
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from birefjax.config import ExperimentConfig, param, section


@dataclasses.dataclass(frozen=True)
class BenchSection:
    """Problem size and repetitions."""

    n_queries: int = param(2048, doc="shading points N", ge=1)
    n_samples: int = param(32768, doc="surface samples M (the cup's set is 31488)", ge=1)
    repeat: int = param(3, doc="timed runs per row (best kept)", ge=1)
    dtypes: tuple[str, ...] = param(("float32", "float64"), doc="dtypes to time", nonempty=True)
    chunks: tuple[tuple[int, int], ...] = param(
        ((16, 65536), (2048, 1024)),
        doc="(chunk_queries, chunk_samples) pairs for the generic gather rows", nonempty=True,
    )
    c_baseline: bool = param(True, doc="build and time the C/OpenMP loop (needs gcc)")

    def validate(self):
        bad = [d for d in self.dtypes if d not in ("float32", "float64")]
        if bad:
            return "dtypes", f"unknown dtype {bad[0]!r} (use 'float32' or 'float64')"
        return None


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    bench: BenchSection = section(BenchSection)


SMOKE = {"bench.n_queries": 256, "bench.n_samples": 2048, "bench.repeat": 1, "bench.chunks": [[16, 65536], [256, 1024]]}

# Seed Table II material (σs = 0.7, σt = 0.714 mm⁻¹, g = 0, η = 1.61).
SIGMA_A, SIGMA_SP, ETA = 0.014, 0.7, 1.61
TARGET_F32 = 3e8  # pairs/s: issue 7's C/OpenMP figure for this machine kind


def textbook_constants(sigma_a=SIGMA_A, sigma_sp=SIGMA_SP, eta=ETA):
    """(α′/4π, z_r, z_v, σ_tr) of Jensen 2001 (F_dr: Egan–Hilgeman fit)."""
    sigma_tp = sigma_a + sigma_sp
    fdr = -1.440 / eta**2 + 0.710 / eta + 0.668 + 0.0636 * eta
    A = (1 + fdr) / (1 - fdr)
    zr = 1 / sigma_tp
    return (sigma_sp / sigma_tp) / (4 * math.pi), zr, zr * (1 + 4 * A / 3), math.sqrt(3 * sigma_a * sigma_tp)


def textbook_dipole(xp, r, c, zr, zv, sigma_tr):
    """Jensen 2001 R(r) with precomputed constants; ``xp`` = jnp or np."""
    dr = xp.sqrt(r * r + zr * zr)
    dv = xp.sqrt(r * r + zv * zv)
    return c * (
        zr * (1 + sigma_tr * dr) * xp.exp(-sigma_tr * dr) / (dr * dr * dr)
        + zv * (1 + sigma_tr * dv) * xp.exp(-sigma_tr * dv) / (dv * dv * dv)
    )


def _numpy_gather(q, s, w, consts, block=256):
    import numpy as np

    dt = q.dtype.type
    k = tuple(dt(v) for v in consts)
    out = np.empty(q.shape[0], q.dtype)
    for a in range(0, q.shape[0], block):
        b = q[a : a + block]
        r = np.sqrt((b[:, 0:1] - s[:, 0]) ** 2 + (b[:, 1:2] - s[:, 1]) ** 2 + (b[:, 2:3] - s[:, 2]) ** 2)
        out[a : a + block] = (textbook_dipole(np, r, *k) * w).sum(1)
    return out


def _c_rows(ctx, q, s, w, consts, repeat):
    """Build the C loop in two flavours and time it on the same arrays."""
    import numpy as np

    cc = shutil.which("gcc")
    if cc is None:
        ctx.log("bench_gather: gcc not found, C baseline skipped")
        return []
    src = Path(__file__).with_name("_gather_baseline.c")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, a in (("q", q), ("s", s), ("w", w)):
            np.ascontiguousarray(a).tofile(os.path.join(tmp, f"{name}.bin"))
        real = ["-DREAL_DOUBLE"] if q.dtype == np.float64 else []
        for label, extra in (("C/OpenMP -O3 -march=native -ffast-math", []),
                             ("C/OpenMP same, -mprefer-vector-width=256", ["-mprefer-vector-width=256"])):
            exe = os.path.join(tmp, "gb")
            subprocess.run([cc, "-O3", "-march=native", "-ffast-math", "-fopenmp", *extra, *real, "-o", exe, str(src), "-lm"],
                           check=True, capture_output=True)
            res = subprocess.run([exe, tmp, str(len(q)), str(len(s)), str(repeat), *(repr(float(v)) for v in consts)],
                                 check=True, capture_output=True, text=True).stdout.split()
            run_s, threads = float(res[0]), int(res[1])
            out = np.fromfile(os.path.join(tmp, "out.bin"), dtype=q.dtype)
            rows.append(dict(impl=label, compile_s=None, run_s=run_s, threads=threads, out=out))
    return rows


def run(cfg, ctx):
    import jax

    jax.config.update("jax_enable_x64", True)  # float64 rows; float32 arrays stay float32
    import numpy as np

    from birefjax.render import gather_compiler_options

    b = cfg.bench
    n, m = b.n_queries, b.n_samples
    pairs = n * m
    pts = _random_points(cfg)
    consts = textbook_constants()
    fast = gather_compiler_options()
    load0 = os.getloadavg()

    t0 = time.perf_counter()
    ref64 = _numpy_gather(pts["q"], pts["s"], pts["w"], consts)
    ref_s = time.perf_counter() - t0
    rows = []
    for dt in ctx.progress(list(b.dtypes), desc="dtypes"):
        rows += _dtype_rows(cfg, ctx, dt, pts, consts, fast)
    # gather_dipole with per-sample η has its own float64 reference: the float64
    # library row, or (float32 only) NumPy float64.
    ref64_eta = next((r["out"] for r in rows if r["dtype"] == "float64" and r["impl"].startswith("gather+scatter.dipole_profile")
                      and "YNN off" in r["impl"]), None)
    ref64_eta = _numpy_eta_reference(pts, consts) if ref64_eta is None else ref64_eta.astype(np.float64)
    np_rate, c_rate = _rates(rows, ref64, ref64_eta, pairs)
    lib_rows = {r["dtype"]: r for r in rows if r["impl"].startswith("gather_dipole (renderer")}
    summary = {
        dt: {
            "gather_dipole_pairs_per_s": r["pairs_per_s"],
            "ratio_vs_numpy": r["ratio_vs_numpy"],
            "ratio_vs_c_openmp": r["ratio_vs_c"],
            "c_openmp_pairs_per_s": c_rate.get(dt),
            "numpy_pairs_per_s": np_rate[dt],
            "compile_s": r["compile_s"],
        }
        for dt, r in lib_rows.items()
    }
    result = {
        "n_queries": n, "n_samples": m, "pairs": pairs, "repeat": b.repeat,
        "material": {"sigma_a": SIGMA_A, "sigma_s_prime": SIGMA_SP, "eta": ETA},
        "renderer_compiler_options": fast,
        "target_pairs_per_s_f32": TARGET_F32,
        "meets_target_f32": lib_rows["float32"]["pairs_per_s"] >= TARGET_F32 if "float32" in lib_rows else None,
        "summary": summary,
        "rows": rows,
        "numpy_f64_reference_s": ref_s,
        "cpu_count": os.cpu_count(),
        "loadavg_before": load0,
        "loadavg_after": os.getloadavg(),
    }
    ctx.write_json("bench_gather.json", result)
    _write_table(cfg, ctx, rows, summary, load0)
    return {"summary": summary, "meets_target_f32": result["meets_target_f32"], "loadavg_before": load0}


def _random_points(cfg):
    """Points in a 80 × 80 × 60 mm box (the cup's extent), weights in [0, 1),
    per-sample η around the seed's 1.61 (the birefringent boundary's spread)."""
    import numpy as np

    b = cfg.bench
    rng = np.random.default_rng(cfg.seed)
    qn = rng.random((b.n_queries, 3)) * np.array([80.0, 80.0, 60.0])
    sn = rng.random((b.n_samples, 3)) * np.array([80.0, 80.0, 60.0])
    wn = rng.random(b.n_samples)
    eta_n = ETA + 0.03 * rng.random(b.n_samples)
    return {"q": qn, "s": sn, "w": wn, "eta": eta_n}


def _dtype_rows(cfg, ctx, dt, pts, consts, fast):
    """Every implementation's row at one dtype (NumPy, C, the library's gathers, the naive broadcast)."""
    import jax.numpy as jnp
    import numpy as np

    from birefjax.render import gather, gather_dipole
    from birefjax.scatter import dipole_profile

    b = cfg.bench
    n, m = b.n_queries, b.n_samples
    qn, sn, wn, eta_n = pts["q"], pts["s"], pts["w"], pts["eta"]
    rows = []
    npd = np.dtype(dt)
    qa, sa, wa = qn.astype(npd), sn.astype(npd), wn.astype(npd)
    t0 = time.perf_counter()
    out_np = _numpy_gather(qa, sa, wa, consts)
    rows.append(dict(dtype=dt, impl="numpy", compile_s=None, run_s=time.perf_counter() - t0, out=out_np, ref="textbook"))
    if b.c_baseline:
        for r in _c_rows(ctx, qa, sa, wa, consts, b.repeat):
            rows.append(dict(r, dtype=dt, ref="textbook"))
    q, s, w, et = (jnp.asarray(a, dtype=dt) for a in (qn, sn, wn, eta_n))
    sig_a, sig_sp = jnp.asarray(SIGMA_A, dt), jnp.asarray(SIGMA_SP, dt)
    lib = lambda q, s, w, et, a=sig_a, b=sig_sp: gather_dipole(q, s, w, a, b, et)
    for label, opts in (("gather_dipole (renderer: YNNPACK off)", fast), ("gather_dipole, default XLA options", {})):
        rows.append(dict(_jax_row(cfg, label, lib, (q, s, w, et), opts), dtype=dt, ref="eta"))
    k = tuple(jnp.asarray(v, dt) for v in consts)
    prof = lambda r, k=k: textbook_dipole(jnp, r, *k)
    for opts_label, opts in (("YNN off", fast), ("default", {})):
        for cq, cs in b.chunks:
            fn = lambda q, s, w, cq=cq, cs=cs, prof=prof: gather(q, s, w, prof, chunk_queries=cq, chunk_samples=cs)
            rows.append(dict(_jax_row(cfg, f"gather+textbook q{cq} s{cs} ({opts_label})", fn, (q, s, w), opts), dtype=dt, ref="textbook"))
        libp = lambda q, s, w, et, a=sig_a, b=sig_sp: gather(q, s, w, lambda dist, e: dipole_profile(dist, a, b, e), chunk_queries=16, chunk_samples=65536, sample_args=(et,))
        rows.append(dict(_jax_row(cfg, f"gather+scatter.dipole_profile q16 s65536 ({opts_label})", libp, (q, s, w, et), opts), dtype=dt, ref="eta"))
        if n * m <= 2**27:  # the naive version materialises N × M values
            naive = lambda q, s, w, prof=prof: (prof(jnp.linalg.norm(q[:, None, :] - s[None, :, :], axis=-1)) * w).sum(-1)
            rows.append(dict(_jax_row(cfg, f"naive broadcast ({opts_label})", naive, (q, s, w), opts), dtype=dt, ref="textbook"))
    return rows


def _jax_row(cfg, label, fn, args, opts):
    """One warm-up call, then the best of `repeat` (compile timed apart)."""
    import jax
    import numpy as np

    from birefjax.cache import compile_cached
    from birefjax.timing import run_compiled

    call, compile_s = compile_cached(fn, *args, compiler_options=opts)
    jax.block_until_ready(call())
    out, _, best = run_compiled(call, repeat=cfg.bench.repeat)
    return dict(impl=label, compile_s=compile_s, run_s=best, out=np.asarray(out))


def _numpy_eta_reference(pts, consts):
    """The per-sample-η dipole gather in NumPy float64 (for float32-only runs)."""
    import jax.numpy as jnp
    import numpy as np

    from birefjax.scatter.dipole import A_coefficient

    qn, sn, wn = pts["q"], pts["s"], pts["w"]
    n = qn.shape[0]
    zv = np.asarray(A_coefficient(jnp.asarray(pts["eta"])))
    st = SIGMA_A + SIGMA_SP
    zvm = (1 + 4 * zv / 3) / st
    ref64_eta = np.empty(n)
    for a in range(0, n, 256):
        blk = qn[a : a + 256]
        r2 = ((blk[:, None, :] - sn[None]) ** 2).sum(-1)
        dr, dv = np.sqrt(r2 + 1 / st**2), np.sqrt(r2 + zvm**2)
        strr = math.sqrt(3 * SIGMA_A * st)
        R = consts[0] * ((1 + strr * dr) * np.exp(-strr * dr) / (st * dr**3) + zvm * (1 + strr * dv) * np.exp(-strr * dv) / dv**3)
        ref64_eta[a : a + 256] = (R * wn).sum(1)
    return ref64_eta


def _rates(rows, ref64, ref64_eta, pairs):
    """Error against the float64 references, pairs/s, and the ratios to NumPy and C (in place)."""
    import numpy as np

    np_rate = {}
    c_rate = {}
    for r in rows:
        ref = ref64 if r.pop("ref") == "textbook" else ref64_eta
        out = r.pop("out").astype(np.float64)
        r["max_rel_err_vs_numpy_f64"] = float(np.max(np.abs(out - ref) / np.abs(ref)))
        r["pairs_per_s"] = pairs / r["run_s"]
        if r["impl"] == "numpy":
            np_rate[r["dtype"]] = r["pairs_per_s"]
        if r["impl"].startswith("C/OpenMP -O3"):
            c_rate[r["dtype"]] = r["pairs_per_s"]
    for r in rows:
        r["ratio_vs_numpy"] = r["pairs_per_s"] / np_rate[r["dtype"]]
        r["ratio_vs_c"] = r["pairs_per_s"] / c_rate[r["dtype"]] if r["dtype"] in c_rate else None
    return np_rate, c_rate


def _write_table(cfg, ctx, rows, summary, load0):
    b = cfg.bench
    n, m = b.n_queries, b.n_samples
    pairs = n * m
    lines = [f"gather N={n} M={m} ({pairs / 1e6:.1f} Mpair), best of {b.repeat}, load {load0[0]:.1f}",
             f"{'impl':58s} {'dtype':8s} {'Mpair/s':>8s} {'xNumPy':>7s} {'xC':>6s} {'compile s':>9s} {'rel.err':>8s}"]
    for r in rows:
        xc = "" if r["ratio_vs_c"] is None else f"{r['ratio_vs_c']:.2f}"
        cs = "" if r["compile_s"] is None else f"{r['compile_s']:.2f}"
        lines.append(f"{r['impl']:58s} {r['dtype']:8s} {r['pairs_per_s'] / 1e6:8.1f} {r['ratio_vs_numpy']:7.1f} {xc:>6s} {cs:>9s} {r['max_rel_err_vs_numpy_f64']:8.1e}")
    for dt, sm in summary.items():
        c = sm["c_openmp_pairs_per_s"]
        lines.append(f"library gather_dipole {dt}: {sm['gather_dipole_pairs_per_s'] / 1e6:.0f} Mpair/s = "
                     f"{sm['ratio_vs_numpy']:.1f}x NumPy" + ("" if c is None else f", {sm['ratio_vs_c_openmp']:.2f}x C/OpenMP ({c / 1e6:.0f} Mpair/s)"))
    text = "\n".join(lines)
    ctx.write_text("bench_gather.txt", text + "\n")
    if not ctx.quiet:
        print(text)
