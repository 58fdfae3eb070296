"""Benchmark: the everyday loop — the same config run twice, the second
time with the compiled programs of the first in the persistent cache.

For each variant of the target config (``smoke``; ``full`` unless this
benchmark itself runs with ``--smoke``) the target is run ``runs`` times as
``birefjax run`` in fresh subprocesses that share one fresh, private cache
folder (``JAX_COMPILATION_CACHE_DIR``). Reported per run:

- ``process_s``: wall time of the whole command (Python start, imports,
  JAX start-up, compile, run, outputs) as a user sees it;
- ``wall_s``, ``compile_s``, ``run_s``: from the run's ``run.json`` (its own
  timer, and the sums of its stages' ``.compile_s`` / ``.run_s``);
- ``rerender_s``: ``timings.json`` ``rerender_new_material.run_s`` (the
  re-render with new material values), where the target writes it;
- ``cache_hits`` / ``cache_misses``: from run.json ``compilation_cache``;
- ``cost_ratio_run``: ``timings.json`` ``cost_ratio_run`` (the run time with
  / without double refraction of paper_cup), where the target writes it.

Each variant's runs also share one fresh array cache
(``BIREFJAX_ARRAY_CACHE_DIR``: tables, plans), so the first run is a fresh
clone's.

Ratios are second / first. The issue's target (#17): second run ≤ 0.5 ×
the first (``target_second_over_first``). The machine is shared: the load
average is recorded; the ratio measured within one benchmark run is what
counts.
"""

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from birefjax.config import ExperimentConfig, param, section
from birefjax.errors import InputError

TARGET_RATIO = 0.5  # issue 17: second run ≤ 0.5× the first


@dataclasses.dataclass(frozen=True)
class BenchSection:
    """What is run, and how often."""

    config: str = param("paper_cup.toml", doc="target config, relative to this config", nonempty=True)
    variants: tuple[str, ...] = param(("smoke", "full"), doc="'smoke' and/or 'full' runs of the target", nonempty=True)
    runs: int = param(2, doc="runs per variant, all sharing one fresh cache folder", ge=2, le=10)
    timeout_s: float = param(1800.0, doc="limit per run of the target", unit="s", gt=0)

    def validate(self):
        bad = [v for v in self.variants if v not in ("smoke", "full")]
        if bad:
            return "variants", f"must be 'smoke' or 'full', got {bad[0]!r}"
        return None


@dataclasses.dataclass(frozen=True)
class Config(ExperimentConfig):
    bench: BenchSection = section(BenchSection)


SMOKE = {"bench.variants": ["smoke"]}


def _read_json(p: Path) -> dict:
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return {}


def _one_run(target: Path, smoke: bool, out: Path, env: dict, precision: str, timeout_s: float) -> dict:
    cmd = [sys.executable, "-m", "birefjax.cli", "run", str(target), "--quiet", "--out", str(out),
           "--set", f"precision={precision}"] + (["--smoke"] if smoke else [])
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s)
    process_s = time.perf_counter() - t0
    if proc.returncode != 0:
        tail = " ".join(proc.stderr.strip().splitlines()[-1:])
        raise RuntimeError(f"{' '.join(cmd)} failed (exit {proc.returncode}): {tail}")
    rec = _read_json(out / "run.json")
    tim = _read_json(out / "timings.json")
    rr = tim.get("rerender_new_material") or {}
    cc = rec.get("compilation_cache") or {}
    return {
        "process_s": process_s,
        "wall_s": rec.get("wall_s"),
        "compile_s": rec.get("compile_s"),
        "run_s": rec.get("run_s"),
        "rerender_s": rr.get("run_s"),
        "rerender_compile_s": rr.get("compile_s"),
        "cost_ratio_run": tim.get("cost_ratio_run"),
        "cache_hits": cc.get("hits"),
        "cache_misses": cc.get("misses"),
        "cache_entries_after": cc.get("entries_after"),
        "loadavg_1min": os.getloadavg()[0],
    }


def _ratio(a, b):
    return (b / a) if isinstance(a, int | float) and isinstance(b, int | float) and a > 0 else None


def run(cfg, ctx):
    b = cfg.bench
    target = ctx.resolve(b.config)
    if not target.is_file():
        raise InputError("target config not found", path=target, key="bench.config")
    env = {k: v for k, v in os.environ.items() if k != "BIREFJAX_CACHE"}
    work = Path(tempfile.mkdtemp(prefix="bench_loop-"))
    load0 = os.getloadavg()
    variants = {}
    try:
        for variant in b.variants:
            cache_dir = work / f"cache-{variant}"  # fresh and private per variant
            env_v = dict(env, JAX_COMPILATION_CACHE_DIR=str(cache_dir), BIREFJAX_ARRAY_CACHE_DIR=str(work / f"arrays-{variant}"))
            runs = []
            for i in range(b.runs):
                ctx.log(f"bench_loop: {target.name} {variant} run {i + 1}/{b.runs}")
                runs.append(_one_run(target, variant == "smoke", work / f"{variant}-{i}", env_v, cfg.precision, b.timeout_s))
            first, second = runs[0], runs[1]
            variants[variant] = {
                "runs": runs,
                "second_over_first_process": _ratio(first["process_s"], second["process_s"]),
                "second_over_first_wall": _ratio(first["wall_s"], second["wall_s"]),
                "second_over_first_compile": _ratio(first["compile_s"], second["compile_s"]),
                "meets_target": (_ratio(first["process_s"], second["process_s"]) or 1e9) <= TARGET_RATIO,
            }
    finally:
        shutil.rmtree(work, ignore_errors=True)
    out = {
        "target": str(target),
        "precision": cfg.precision,
        "variants": variants,
        "target_second_over_first": TARGET_RATIO,
        "cpu_count": os.cpu_count(),
        "loadavg_before": load0,
        "loadavg_after": os.getloadavg(),
    }
    ctx.write_json("bench_loop.json", out)
    lines = [f"{'variant':8s} {'run':>3s} {'process_s':>9s} {'wall_s':>7s} {'compile_s':>9s} {'rerender_s':>10s} {'hits':>5s} {'misses':>6s} {'bire/iso':>8s}"]

    def f(x, w, p=2):
        return f"{x:{w}.{p}f}" if isinstance(x, int | float) else f"{'-':>{w}s}"

    for name, v in variants.items():
        for i, r in enumerate(v["runs"]):
            lines.append(f"{name:8s} {i + 1:3d} {f(r['process_s'], 9)} {f(r['wall_s'], 7)} {f(r['compile_s'], 9)} "
                         f"{f(r['rerender_s'], 10)} {r['cache_hits']!s:>5s} {r['cache_misses']!s:>6s} {f(r['cost_ratio_run'], 8)}")
        lines.append(f"{name:8s} second/first: process {f(v['second_over_first_process'], 4)}, wall {f(v['second_over_first_wall'], 4)}, "
                     f"compile {f(v['second_over_first_compile'], 4, 3)} (target ≤ {TARGET_RATIO}: {'met' if v['meets_target'] else 'NOT met'})")
    lines.append(f"load average {load0[0]:.1f} before, {out['loadavg_after'][0]:.1f} after ({os.cpu_count()} CPUs)")
    print("\n".join(lines))
    return out
