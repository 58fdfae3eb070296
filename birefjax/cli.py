"""The ``birefjax`` command line.

Imports are lazy: ``birefjax --help`` starts no JAX. Every user-input problem
(config, mesh, data file) ends as one line on stderr and exit code 2.

An experiment module is checked once, at load, against the contract of
:mod:`birefjax.experiment` (``Config`` and ``run``; optional ``SMOKE``,
``HOST_DEVICES`` and two hooks); the CLI then reads the resulting
:class:`~birefjax.experiment.ExperimentSpec`, never the module.

Before a run (and in ``birefjax check``, through the same :func:`preflight`)
the config is resolved and validated, every input file it names is checked
(:func:`birefjax.config.check_files`), photon counts are bounded
(:data:`MAX_PHOTONS`), every diffusion profile it names is registered and,
with ``"mc_table"``, every medium lies on the table grid
(:mod:`birefjax.scene.preflight`), and ``run.devices`` is checked against the
devices present;
an experiment module may add its own checks with two optional hooks, called
before any output folder exists and before JAX starts:

- ``check_inputs(cfg, config_path)``: validate data-file contents (raise
  :class:`~birefjax.errors.InputError`);
- ``estimate_memory(cfg) -> (bytes, key)``: peak memory of the run and the
  config key that drives it; a run that cannot fit this machine's memory is
  refused naming that key. Without the hook, the largest image the config
  asks for (a section with ``width`` and ``height``) is the lower bound
  checked (:func:`image_memory_lower_bound`).

Every run uses the persistent compilation cache (:mod:`birefjax.cache`)
unless ``cache = false`` or ``BIREFJAX_CACHE=0``.
"""

import argparse
import importlib.util
import os
import sys
import time
from pathlib import Path

from .errors import InputError, RunFailed

EPILOG = """\
examples:
  birefjax run configs/paper_cup.toml              render the seed paper's cup
  birefjax run configs/paper_cup.toml --smoke      the same, CI-sized (seconds)
  birefjax run configs/beam_spot.toml --set medium.delta_n=0.0 --out runs/iso
  birefjax check configs/paper_cup.toml            validate a config and its files, compute nothing
  birefjax schema paper_cup                        list a config's keys, units, defaults
  birefjax info                                    versions, JAX backend and devices, cache
  birefjax cache clear                             delete the compiled programs (only those)
  birefjax export runs/fit/fitted_medium.toml --to mitsuba --scene-unit m
                                                   a fitted material as a Mitsuba 3 (or pbrt-v4) fragment

Units: mm for lengths, mm^-1 for coefficients, nm for wavelengths, degrees
where a key ends in _deg. Outputs go to runs/<config>-<hash>/ with run.json
(provenance and timings) and config.resolved.toml (reproduces the run).
Compiled XLA programs are kept in $XDG_CACHE_HOME/birefjax/jax-cache (or
~/.cache/birefjax/jax-cache; $JAX_COMPILATION_CACHE_DIR wins when set) and
reused by later runs; off: BIREFJAX_CACHE=0 or `cache = false` in a config.
"""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="birefjax",
        description=(
            "Render and measure translucent birefringent materials (JAX). "
            "Runs research experiments from TOML configs."
        ),
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    r = sub.add_parser(
        "run",
        help="run the experiment a config names",
        description="Run the experiment named by `experiment = \"...\"` in CONFIG "
        "(a function in experiments/<name>.py) and write a run directory.",
    )
    r.add_argument("config", type=Path, help="path to a configs/*.toml file")
    r.add_argument("--out", type=Path, default=None, help="run directory (default runs/<config>-<hash>)")
    r.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="override a config key; VALUE is parsed as TOML (repeatable), e.g. --set render.width=64",
    )
    r.add_argument("--smoke", action="store_true", help="CI-sized variant of the experiment (seconds)")
    r.add_argument("--overwrite", action="store_true", help="replace an existing run directory")
    r.add_argument("--quiet", action="store_true", help="no progress output")

    f = sub.add_parser(
        "fit", help="fit material parameters (a run of a fitting config)",
        description="Same as `run`, for configs whose experiment fits parameters.",
    )
    for a in r._actions[1:]:
        f._add_action(a)

    c = sub.add_parser(
        "check", help="validate a config and the files it names, without computing",
        description="Resolve CONFIG (with --set overrides, --smoke), validate its keys, types and "
        "ranges, and check that every input file it names exists and is readable. "
        "Prints `ok: CONFIG (EXPERIMENT)` and exits 0, or one line and exit 2.",
    )
    c.add_argument("config", type=Path, help="path to a configs/*.toml file")
    c.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="override a config key (as for run)",
    )
    c.add_argument("--smoke", action="store_true", help="check the CI-sized variant")

    k = sub.add_parser(
        "cache", help="the persistent compilation cache: where it is, how big, clear it",
        description="Compiled XLA programs reused across runs. `info`: location, entries, size; "
        "`clear`: delete the compiled programs (nothing else: no profile tables, no runs).",
    )
    k.add_argument("action", choices=["info", "clear"], help="info or clear")
    k.add_argument("--dir", type=Path, default=None, help="cache folder (default: the one runs use)")

    e = sub.add_parser(
        "export", help="write a material TOML as a pbrt-v4 or Mitsuba 3 scene fragment",
        description="Convert the [medium] table of MATERIAL (the fitted_medium.toml that fit_profile "
        "writes, or any config with a [medium] table) into a pbrt-v4 subsurface material + homogeneous "
        "medium, or a Mitsuba 3 homogeneous medium + dielectric boundary. Coefficients are birefjax's "
        "mm^-1 with the renderer's `scale` set for --scene-unit; sigma_s = sigma_s'/(1-g) with the "
        "file's g. Neither format has a uniaxial medium: delta_n and the optic axis are dropped (said "
        "in the output and on stderr). A fit marked `adequate = false` or `success = false` (its [fit] "
        "table) is exported with a warning that says why.",
    )
    e.add_argument("material", type=Path, help="material TOML with a [medium] table")
    e.add_argument("--to", required=True, choices=["pbrt", "mitsuba"], help="target renderer's format")
    e.add_argument("--out", default=None, metavar="PATH",
                   help="output file (default: MATERIAL with .pbrt or .xml); '-' prints to stdout")
    e.add_argument("--scene-unit", default="mm", choices=["mm", "cm", "m"],
                   help="length unit of the target scene (sets the format's `scale`; default mm)")
    e.add_argument("--name", default=None, help="prefix of the exported ids (default: MATERIAL's file stem)")
    e.add_argument("--overwrite", action="store_true", help="replace an existing output file")

    s = sub.add_parser("schema", help="list an experiment's config keys with units and defaults")
    s.add_argument("experiment", help="experiment name or config path")

    sub.add_parser("info", help="print versions, JAX backend and devices, x64 state")
    sub.add_parser("list", help="list the experiments found")
    return p


def experiments_dirs(config_path: Path | None = None) -> list[Path]:
    dirs = []
    env = os.environ.get("BIREFJAX_EXPERIMENTS")
    if env:
        dirs.append(Path(env))
    if config_path is not None:
        dirs.append(config_path.resolve().parent.parent / "experiments")
    dirs.append(Path.cwd() / "experiments")
    dirs.append(Path(__file__).resolve().parent.parent / "experiments")
    seen, out = set(), []
    for d in dirs:
        if d.is_dir() and d.resolve() not in seen:
            seen.add(d.resolve())
            out.append(d)
    return out


def load_experiment(name: str, config_path: Path | None = None):
    """Import ``experiments/<name>.py`` (by path), check it against the
    experiment contract and return its
    :class:`~birefjax.experiment.ExperimentSpec`."""
    from .experiment import checked_experiment

    if not name.replace("_", "").isalnum():
        raise InputError(f"experiment name {name!r} is not a valid module name", key="experiment")
    for d in experiments_dirs(config_path):
        f = d / f"{name}.py"
        if f.is_file():
            if str(d) not in sys.path:
                sys.path.insert(0, str(d))
            spec = importlib.util.spec_from_file_location(f"birefjax_experiment_{name}", f)
            mod = importlib.util.module_from_spec(spec)
            sys.modules[spec.name] = mod
            spec.loader.exec_module(mod)
            return checked_experiment(mod, name, f)
    where = ", ".join(str(d) for d in experiments_dirs(config_path)) or "no experiments/ folder found"
    raise InputError(f"unknown experiment {name!r} (looked in {where})", path=config_path, key="experiment")


def resolve_config(config_path: Path, overrides, smoke: bool):
    """Read, override and validate a config. Returns (ExperimentSpec, cfg)."""
    from . import config as C

    raw = C.read_toml(config_path)
    name = raw.get("experiment")
    for item in overrides:
        parts, value = C.parse_override(item)
        if parts == ["experiment"]:
            name = value
    if not isinstance(name, str) or not name:
        raise InputError("missing `experiment = \"...\"`", path=config_path, key="experiment")
    mod = load_experiment(name, config_path)
    smoke_over = list(mod.SMOKE.items()) if smoke else []
    smoke_over = [(k.split("."), v) for k, v in smoke_over]
    raw = C.apply_overrides(raw, smoke_over)
    raw = C.apply_overrides(raw, overrides)
    cfg = C.build(mod.Config, raw, path=config_path)
    return mod, cfg


def available_memory_bytes() -> int | None:
    """Memory this process may use: MemAvailable from /proc/meminfo, else the
    physical memory; ``None`` when neither is known."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def image_memory_lower_bound(cfg) -> tuple[int, str] | None:
    """The memory of the largest image a config asks for, as a lower bound
    of its run's need: every section with integer ``width`` and ``height``
    (a camera, a slice) is taken as an image of ``width × height`` RGB pixels
    in the run's precision. Returns ``(bytes, key of the larger side)`` or
    ``None`` (no such section). Used when an experiment has no
    ``estimate_memory`` hook."""
    import dataclasses

    itemsize = 8 if getattr(cfg, "precision", "float32") == "float64" else 4
    best = None

    def walk(node, prefix):
        nonlocal best
        w, h = getattr(node, "width", None), getattr(node, "height", None)
        if isinstance(w, int) and isinstance(h, int) and not isinstance(w, bool) and not isinstance(h, bool):
            need = w * h * 3 * itemsize
            key = f"{prefix}.width" if w >= h else f"{prefix}.height"
            if best is None or need > best[0]:
                best = (need, key.lstrip("."))
        for f in dataclasses.fields(node):
            v = getattr(node, f.name)
            if dataclasses.is_dataclass(v):
                walk(v, f"{prefix}.{f.name}")

    walk(cfg, "")
    return best


# Photon counts: a practical ceiling per key (above it a run takes weeks at
# the measured rates) and the nominal rate of check's time estimate (the slab
# walk's 6 450 photons/s measured on a 2-core CPU, issue 29; a mesh walk is
# ~10x slower, an accelerator much faster).
MAX_PHOTONS = 10**10
NOMINAL_PHOTONS_PER_S = 6450.0


def photon_counts(cfg) -> list[tuple[str, int]]:
    """``[(dotted key, value)]`` of every integer field whose name ends in ``photons``."""
    from .config import walk_fields

    return [(key, v) for key, f, v in walk_fields(cfg)
            if f.name.endswith("photons") and isinstance(v, int) and not isinstance(v, bool)]


def _duration(s: float) -> str:
    for unit, n in (("days", 86400), ("h", 3600), ("min", 60)):
        if s >= n:
            return f"{s / n:.3g} {unit}"
    return f"{s:.2g} s"


def photon_estimate(cfg) -> str | None:
    """check's line on the Monte Carlo a config asks for (None without photons)."""
    counts = [(k, v) for k, v in photon_counts(cfg) if v > 0]
    if not counts:
        return None
    total = sum(v for _, v in counts)
    big = max(counts, key=lambda kv: kv[1])
    return (f"Monte Carlo: {total:.3g} photons over its photon keys (largest {big[0]} = {big[1]:.3g}; an experiment may run a key for several cases), at least "
            f"{_duration(total / NOMINAL_PHOTONS_PER_S)} at a nominal {NOMINAL_PHOTONS_PER_S:.0f} photons/s "
            "(the slab walk on a 2-core CPU; a mesh walk is ~10x slower)")


def preflight(mod, cfg, config_path: Path):
    """Every check that needs no computation: input files named by the
    config, the experiment's ``check_inputs`` and ``estimate_memory`` hooks.
    Raises :class:`InputError` (one line)."""
    from . import config as C
    from .scene import preflight as scene_checks

    C.check_files(cfg, config_path)
    for key, n in photon_counts(cfg):
        if n > MAX_PHOTONS:
            raise InputError(f"{n:.3g} photons is more than {MAX_PHOTONS:.0e} (about "
                             f"{_duration(n / NOMINAL_PHOTONS_PER_S)} at {NOMINAL_PHOTONS_PER_S:.0f} photons/s)",
                             path=config_path, key=key)
    scene_checks.check_profiles(cfg, config_path)
    scene_checks.check_table_media(cfg, config_path)
    scene_checks.check_slab_media(cfg, config_path)
    check_devices(mod, cfg, config_path)
    hook = mod.check_inputs
    if callable(hook):
        hook(cfg, config_path)
    estimate = mod.estimate_memory
    found = estimate(cfg) if callable(estimate) else image_memory_lower_bound(cfg)
    if found is not None:
        need, key = found
        have = available_memory_bytes()
        if have is not None and need > have:
            what = "needs about" if callable(estimate) else "asks for an image of at least"
            raise InputError(
                f"{what} {need / 2**30:.3g} GiB of memory, this machine has {have / 2**30:.3g} GiB available",
                path=config_path, key=key,
            )


def check_devices(mod, cfg, config_path=None):
    """``run.devices`` no more than this machine has (what :func:`start_devices`
    would refuse after the run started). Skipped for a multi-host run, whose
    backend must not start before ``jax.distributed.initialize``."""
    from . import parallel

    if not cfg.run.devices or parallel.distributed_settings(cfg.run) is not None:
        return
    use_host_devices(mod)
    try:
        parallel.resolve_devices(cfg.run.devices, key="run.devices")
    except InputError as e:
        raise InputError(str(e), path=config_path) from None


def setup_cache(cfg) -> dict:
    """Turn the persistent compilation cache on (default) or off for this run;
    returns what run.json records of it before the run."""
    from . import cache

    if not getattr(cfg, "cache", True):
        cache.disable_cache()
        return {"enabled": False, "off_by": "config key cache = false"}
    if cache.cache_disabled_by_env():
        cache.disable_cache()
        return {"enabled": False, "off_by": f"{cache.ENV_SWITCH}={os.environ.get(cache.ENV_SWITCH)}"}
    try:
        folder = cache.enable_cache()
    except OSError as e:
        # the cache only saves time: a folder that cannot be made is no reason to stop
        cache.disable_cache()
        where = cache.default_cache_dir()
        print(f"birefjax: warning: compile cache off ({where}: {e.strerror or e})", file=sys.stderr)
        return {"enabled": False, "off_by": f"cannot create {where}"}
    cache.reset_counts()
    return {"enabled": True, "dir": str(folder), "entries_before": cache.cache_info(folder)["entries"]}


def cache_record(before: dict, label: str = "") -> dict:
    from . import cache

    if not before.get("enabled"):
        return before
    stats = cache.cache_stats()
    cache.record_run_stats(before["dir"], stats["hits"], stats["misses"], label)
    info = cache.cache_info(before["dir"])
    return {**before, **{k: stats[k] for k in ("hits", "misses", "written")},
            "entries_after": info["entries"], "bytes_after": info["bytes"]}


def use_host_devices(mod):
    """Experiments that set ``HOST_DEVICES = True`` (independent streams, e.g.
    the Monte Carlo walk) get one XLA CPU device per core. Must run before
    JAX starts its backend; an XLA_FLAGS setting of the user's wins."""
    flags = os.environ.get("XLA_FLAGS", "")
    if mod.HOST_DEVICES and "host_platform_device_count" not in flags:
        n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()


def start_devices(cfg):
    """``[run]``: ``jax.distributed.initialize`` for a multi-host run
    (config or BIREFJAX_COORDINATOR/…; before JAX starts its backend), and
    the device count ``devices=None`` means in the batched stages."""
    from . import parallel

    parallel.initialize_distributed(parallel.distributed_settings(cfg.run))
    if cfg.run.devices:
        parallel.resolve_devices(cfg.run.devices, key="run.devices")  # too many: one line, exit 2
    parallel.set_default_devices(cfg.run.devices)
    parallel.devices_used(reset=True)


def devices_record() -> dict:
    """run.json's ``devices``: what was present and what each stage used."""
    import jax

    from . import parallel

    return {"available": len(jax.local_devices()), "processes": jax.process_count(),
            "global": jax.device_count(), "stages": parallel.devices_used()}


def set_precision(precision: str):
    import jax

    jax.config.update("jax_enable_x64", precision == "float64")


def cmd_run(args) -> int:
    from . import config as C
    from . import runs

    t_start = time.perf_counter()
    mod, cfg = resolve_config(args.config, args.overrides, args.smoke)
    preflight(mod, cfg, args.config)
    digest = C.config_hash(cfg)
    final = args.out or Path("runs") / f"{args.config.stem}{'-smoke' if args.smoke else ''}-{digest[:10]}"
    tmp = runs.prepare_run_dir(final, args.overwrite)
    ok = False
    try:
        use_host_devices(mod)
        start_devices(cfg)
        set_precision(cfg.precision)
        cache_before = setup_cache(cfg)
        ctx = runs.RunContext(
            out_dir=tmp, final_dir=Path(final), smoke=args.smoke,
            config_path=args.config.resolve(), quiet=args.quiet,
        )
        record = runs.base_record(sys.argv, cfg, digest)
        record["smoke"] = args.smoke
        record["jax"] = runs.jax_environment()
        record["dtype"] = record["jax"]["default_float"]
        ctx.write_text("config.resolved.toml", C.dumps_toml(cfg))
        ctx.log(f"birefjax: running {cfg.experiment} → {final}")
        t0 = time.perf_counter()
        results = mod.run(cfg, ctx)
        wall = time.perf_counter() - t0
        record["results"] = results
        record["timings"] = dict(ctx.timings.values)
        record["wall_s"] = time.perf_counter() - t_start
        record["experiment_wall_s"] = wall
        record["compile_s"] = ctx.timings.total(".compile_s")
        record["run_s"] = ctx.timings.total(".run_s")
        record.update(ctx.extra)
        record["devices"] = devices_record()
        record["compilation_cache"] = cache_record(cache_before, f"{args.config}{' --smoke' if args.smoke else ''}")
        ctx.write_json("run.json", record)
        from . import parallel

        if not parallel.is_lead_process():  # several processes: process 0 writes the run
            print(f"birefjax: process {parallel.process_index()} of {record['devices']['processes']} done; "
                  f"process 0 writes {final}")
            return 0
        runs.commit_run_dir(tmp, Path(final))
        ok = True
        cc = record["compilation_cache"]
        hits = f"; compile cache: {cc['hits']} hits, {cc['misses']} misses" if cc.get("enabled") else ""
        print(f"birefjax: wrote {final} in {record['wall_s']:.1f} s{hits}")
        return 0
    finally:
        if not ok:
            import shutil

            shutil.rmtree(tmp, ignore_errors=True)


def cmd_check(args) -> int:
    mod, cfg = resolve_config(args.config, args.overrides, args.smoke)
    preflight(mod, cfg, args.config)
    print(f"ok: {args.config} ({cfg.experiment})")
    mc = photon_estimate(cfg)
    if mc:
        print(f"  {mc}")
    return 0


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return str(n)


def _cache_lines(path=None) -> list[str]:
    from . import cache

    info = cache.cache_info(path)
    if cache.cache_disabled_by_env():
        state = f"off ({cache.ENV_SWITCH}={os.environ.get(cache.ENV_SWITCH)})"
    else:
        state = "on for runs (off: BIREFJAX_CACHE=0 or cache = false in a config)"
    src = f" (from ${cache.JAX_ENV_DIR})" if path is None and os.environ.get(cache.JAX_ENV_DIR) else ""
    last = info["last"]
    last = f"; last run {last['hits']} / {last['misses']} ({last['run']}, {last['utc']})" if last else ""
    return [
        f"{'compile cache':16s} {info['dir']}{src}",
        f"{'cache state':16s} {state}",
        f"{'cache entries':16s} {info['entries']} compiled programs, {_size(info['bytes'])}",
        f"{'cache hits/miss':16s} {info['hits']} / {info['misses']} over {info['runs']} runs since the last clear{last}",
    ]


def cmd_cache(args) -> int:
    from . import cache

    if args.dir is not None and args.dir.exists() and not args.dir.is_dir():
        raise InputError("is not a folder (the cache folder holds compiled programs)", path=args.dir, key="--dir")
    if args.action == "info":
        print("\n".join(_cache_lines(args.dir)))
        return 0
    out = cache.clear_cache(args.dir)
    print(f"birefjax: removed {out['removed']} compiled programs ({_size(out['bytes'])}) from {out['dir']}")
    return 0


def cmd_export(args) -> int:
    from .export import export_material

    text, path, warnings = export_material(args.material, args.to, out=args.out, scene_unit=args.scene_unit,
                                           name=args.name, overwrite=args.overwrite)
    for w in warnings:
        print(f"birefjax: warning: {w}", file=sys.stderr)
    if path is None:
        sys.stdout.write(text)
    else:
        print(f"birefjax: wrote {path} ({args.to}, scene unit {args.scene_unit})")
    return 0


def cmd_schema(args) -> int:
    from . import config as C

    name = args.experiment
    path = None
    if name.endswith(".toml"):
        path = Path(name)
        name = C.read_toml(path).get("experiment", "")
    mod = load_experiment(name, path)
    print(f"experiment {name}: {mod.doc.splitlines()[0] if mod.doc else ''}")
    print("\n".join(C.describe(mod.Config)))
    return 0


def cmd_list(args) -> int:
    for d in experiments_dirs():
        for f in sorted(d.glob("*.py")):
            if not f.name.startswith("_"):
                print(f"{f.stem:24s} {f}")
    return 0


def cmd_info(args) -> int:
    from . import runs

    for k, v in runs.package_versions().items():
        print(f"{k:16s} {v}")
    env = runs.jax_environment()
    print(f"{'jax backend':16s} {env['backend']}")
    print(f"{'jax devices':16s} {', '.join(env['devices'])}")
    print(f"{'x64':16s} {env['x64']}")
    git = runs.git_revision()
    print(f"{'git':16s} {git['commit']} {'(dirty)' if git['dirty'] else ''}")
    print("\n".join(_cache_lines()))
    return 0


def main(argv=None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        return {
            "run": cmd_run, "fit": cmd_run, "check": cmd_check, "cache": cmd_cache,
            "schema": cmd_schema, "info": cmd_info, "export": cmd_export, "list": cmd_list,
        }[args.command](args)
    except InputError as e:
        # one line, whatever the message holds (a quoted key may contain a newline),
        # on a line of its own (a progress bar left open by the error is cleared first)
        _close_progress_bars()
        print(f"birefjax: error: {' '.join(str(e).splitlines())}", file=sys.stderr)
        return 2
    except RunFailed as e:
        print(f"birefjax: error: {' '.join(str(e).splitlines())} (no partial run was kept)", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("birefjax: interrupted; no partial run was kept", file=sys.stderr)
        return 130
    except RuntimeError as e:
        # XLA's allocator failing on work too large for this machine (what the
        # preflight's lower bound did not catch): one line, like bad input.
        if not _is_out_of_memory(e):
            raise
        first = " ".join(str(e).split())[:200]
        print(f"birefjax: error: {getattr(args, 'config', '')}: ran out of memory ({first}); "
              "reduce the image size or sample counts (no partial run was kept)", file=sys.stderr)
        return 2


def _close_progress_bars():
    """Close the tqdm bars an exception left open (``leave=False`` bars clear
    their line), so that an error is not glued to a bar on stderr."""
    tqdm = sys.modules.get("tqdm")
    if tqdm is None:
        return
    for bar in list(tqdm.tqdm._instances):
        bar.close()


def _is_out_of_memory(e: BaseException) -> bool:
    """A JAX/XLA runtime error reporting an exhausted allocation."""
    jax = sys.modules.get("jax")
    if jax is None or not isinstance(e, getattr(jax.errors, "JaxRuntimeError", ())):
        return False
    text = str(e)
    return "RESOURCE_EXHAUSTED" in text or "Out of memory" in text


if __name__ == "__main__":
    sys.exit(main())
