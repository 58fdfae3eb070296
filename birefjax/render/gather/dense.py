"""Point-based multiple-scattering gather (Jensen & Buhler 2002, flat sum).

    M(x_i) = Σ_j w_j Rd(|x_i − x_j|)

with x_i the shading (query) points, x_j the surface sample points and
w_j = E_j A_j their weights (irradiance × area). Rd is any radial profile
(``birefjax.scatter.dipole_profile`` or a registry profile), evaluated
elementwise.

Performance rules measured on this CPU kind (``experiments/bench_gather.py``):

- never form the N×M matrix and ``@ w`` (XLA cannot fuse a producer into a
  dot, so the matrix is materialised); we multiply and reduce instead;
- positions are split into x/y/z columns (SoA), not ``(N,1,3)−(1,M,3)``;
- memory is bounded by two chunk sizes: ``lax.map`` over blocks of
  ``chunk_queries`` shading points and, inside, ``lax.scan`` over blocks of
  ``chunk_samples`` sample points; the working set is
  ``chunk_queries × chunk_samples`` values. Which pair is fastest depends on
  the XLA:CPU fusion path (YNNPACK on: short sample rows; off: few query
  rows and whole sample rows); ``experiments/bench_gather.py`` measures both.

Padding: queries are padded by repeating the last point (results dropped);
samples are padded with weight 0 at the last sample's position, so the
profile must be finite for every r ≥ 0 (every profile in ``birefjax.scatter``
is; the dipole is finite at r = 0).
"""

import functools

import jax
import jax.numpy as jnp

DEFAULT_CHUNK_QUERIES = 2048
DEFAULT_CHUNK_SAMPLES = 1024

# XLA:CPU option that turns the YNNPACK custom fusion off for one program
# (``jax.jit(..., compiler_options=...)`` or ``.compile(compiler_options=...)``):
# the dipole gather then runs as one vectorised XLA loop over whole sample
# rows. Measured on this CPU kind (experiments/bench_gather.py,
# papers/gao-xiao/rendering.md): 409 vs 200 Mpair/s in float32 for
# q16 × whole rows. Per program, so the rest of a process keeps the default.
_YNN_OFF = {"xla_cpu_experimental_ynn_fusion_type": ""}


def _pad_rows(x, multiple, fill_last=True):
    n = x.shape[0]
    pad = (-n) % multiple
    if pad == 0:
        return x
    tail = jnp.repeat(x[-1:], pad, axis=0) if fill_last else jnp.zeros((pad,) + x.shape[1:], x.dtype)
    return jnp.concatenate([x, tail], axis=0)


def gather(
    query_points,
    sample_points,
    weights,
    profile_fn,
    *,
    chunk_queries: int = DEFAULT_CHUNK_QUERIES,
    chunk_samples: int = DEFAULT_CHUNK_SAMPLES,
    sample_args: tuple = (),
    squared_distance: bool = False,
):
    r"""$M_i = \sum_j w_j\, R_d(\lVert x_i - x_j\rVert)$, chunked, memory bounded.

    **Arguments:**

    - ``query_points``: ``(N, 3)`` shading points, mm.
    - ``sample_points``: ``(M, 3)`` surface sample points, mm.
    - ``weights``: ``(M,)`` weights w_j (e.g. irradiance × area, W); use
      ``jax.vmap`` over a leading channel axis for RGB/spectral weights.
    - ``profile_fn``: ``r -> Rd(r)`` elementwise (any shape in, same shape
      out), mm⁻²; material values are closed over (they stay traced).
    - ``chunk_queries``, ``chunk_samples``: static block sizes; the working
      set is their product.
    - ``sample_args``: optional tuple of ``(M,)`` per-sample profile
      parameters (e.g. a per-sample relative index); then the profile is
      called as ``profile_fn(r, *args)`` with each arg shaped ``(1, block)``.
    - ``squared_distance`` (static): hand the profile r² instead of r (saves
      the square root per pair for profiles written in r², such as
      :func:`birefjax.scatter.dipole_optical`).

    **Returns:** ``(N,)`` gathered exitance M_i (units of w × mm⁻²), in the
    dtype of the inputs.
    """
    n = query_points.shape[0]
    m = sample_points.shape[0]
    cq = max(1, min(chunk_queries, n))
    cs = max(1, min(chunk_samples, m))
    q = _pad_rows(query_points, cq)
    s = _pad_rows(sample_points, cs)
    w = _pad_rows(weights, cs, fill_last=False)
    args_blocks = tuple(_pad_rows(a, cs).reshape(-1, cs) for a in sample_args)
    # SoA sample columns, grouped into scan blocks: (blocks, 3, cs) and (blocks, cs).
    s_blocks = jnp.transpose(s.reshape(-1, cs, 3), (0, 2, 1))
    w_blocks = w.reshape(-1, cs)
    q_blocks = q.reshape(-1, cq, 3)

    def one_query_block(qb):
        qx, qy, qz = qb[:, 0:1], qb[:, 1:2], qb[:, 2:3]  # (cq, 1)

        def step(acc, blk):
            sb, wb, ab = blk
            dx = qx - sb[0][None, :]
            dy = qy - sb[1][None, :]
            dz = qz - sb[2][None, :]
            r2 = dx * dx + dy * dy + dz * dz
            rd = profile_fn(r2 if squared_distance else jnp.sqrt(r2), *(a[None, :] for a in ab))
            return acc + jnp.sum(rd * wb[None, :], axis=1), None

        acc0 = jnp.zeros((cq,), dtype=jnp.result_type(qb, w_blocks))
        if s_blocks.shape[0] == 1:
            out, _ = step(acc0, (s_blocks[0], w_blocks[0], tuple(a[0] for a in args_blocks)))
            return out
        out, _ = jax.lax.scan(step, acc0, (s_blocks, w_blocks, args_blocks))
        return out

    if q_blocks.shape[0] == 1:
        out = one_query_block(q_blocks[0])[None]
    else:
        out = jax.lax.map(one_query_block, q_blocks)
    return out.reshape(-1)[:n]


@functools.cache
def gather_compiler_options() -> dict:
    """XLA compiler options under which :func:`gather_dipole` is fastest on
    the default backend: YNNPACK fusion off on CPU (``{}`` elsewhere, or if
    this jaxlib does not know the option). Pass them to ``jax.jit(...,
    compiler_options=...)`` or to an AOT ``.compile(compiler_options=...)``
    of the program that contains the gather."""
    if jax.default_backend() != "cpu":
        return {}
    try:
        jax.jit(lambda x: x + 1, compiler_options=_YNN_OFF).lower(jnp.zeros(())).compile()
    except Exception:  # an unknown option name in another jaxlib
        return {}
    return dict(_YNN_OFF)


def gather_dipole(
    query_points,
    sample_points,
    weights,
    sigma_a,
    sigma_s_prime,
    eta,
    *,
    exact_fdr: bool = False,
    chunk_queries: int = 16,
    chunk_samples: int = 65536,
):
    r"""Classical-dipole gather $M_i = \sum_j w_j R_d(\lVert x_i - x_j\rVert; \eta_j)$.

    The same sum as :func:`gather` with ``birefjax.scatter.dipole_profile``
    (Jensen et al. 2001), written for throughput: everything that depends on
    the material or on a sample (α′σt′²/4π folded into the weights, μ, and
    ẑ_v(η_j) per sample) is computed once, outside the pair loop, and the
    pair kernel is :func:`birefjax.scatter.dipole_optical` of the squared
    optical distance (r²σt′², no square root of r, no branch): the kernel of
    :meth:`birefjax.scatter.DipoleProfile.pair_kernel`.

    **Arguments:** as :func:`gather`, plus ``sigma_a``, ``sigma_s_prime``
    (scalars, mm⁻¹; ``jax.vmap`` over channels) and ``eta``: the relative
    index, a scalar or ``(M,)`` per sample (the birefringent boundary's
    per-sample η). ``exact_fdr`` as in ``dipole_profile``.

    Fastest on CPU with :func:`gather_compiler_options` applied to the
    enclosing program and the defaults here (16 queries × whole sample rows
    up to 65536; larger M is scanned in blocks, which the YNNPACK path
    prefers). Differs from ``dipole_profile`` only beyond ρ = rσt′ = 1e9,
    where that returns exactly 0 and this keeps the (≤ 1e-27) tail.
    """
    from ...scatter.dipole import DIPOLE

    k = DIPOLE.pair_kernel(sigma_a, sigma_s_prime, eta, exact_fdr=exact_fdr)
    (zv,) = k.args
    if jnp.ndim(zv) == 0:  # one η for every sample: ẑ_v closed over, no per-sample argument
        fn, args = (lambda r2: k.fn(r2, zv)), ()
    else:
        fn, args = k.fn, k.per_sample(sample_points.shape[0])
    return gather(
        query_points, sample_points, k.weigh(weights), fn, chunk_queries=chunk_queries, chunk_samples=chunk_samples,
        sample_args=args, squared_distance=True,
    )


def gather_numpy(query_points, sample_points, weights, profile_fn, *, chunk_queries: int = 256):
    """NumPy reference of the same sum (row blocks of ``chunk_queries``); for
    tests and the benchmark baseline. ``profile_fn`` must accept numpy arrays."""
    import numpy as np

    q = np.asarray(query_points)
    s = np.asarray(sample_points)
    w = np.asarray(weights)
    out = np.empty(q.shape[0], dtype=np.result_type(q, s, w))
    sx, sy, sz = s[:, 0], s[:, 1], s[:, 2]
    for a in range(0, q.shape[0], chunk_queries):
        b = q[a : a + chunk_queries]
        dx = b[:, 0:1] - sx
        dy = b[:, 1:2] - sy
        dz = b[:, 2:3] - sz
        r = np.sqrt(dx * dx + dy * dy + dz * dz)
        out[a : a + chunk_queries] = (profile_fn(r) * w).sum(axis=1)
    return out
