"""The jitted photon-packet random walk (one fixed-size batch of lanes).

Internal module: :func:`birefjax.montecarlo.simulate_slab` is the public
entry; the model choices are explained in ``papers/montecarlo.md``.

Layout and loop structure (chosen by measurement on the 2-core CPU):

- ``batch`` photon lanes in structure-of-arrays form (x, y, z, ux, … each a
  ``(batch,)`` array) run in lock-step inside ``lax.while_loop``.
- Each loop body is a *flush* followed by ``flush_every`` purely element-wise
  transport steps. A photon that leaves, is killed by roulette or (with a
  birefringent boundary) reaches a face is *parked* in its lane; the flush
  resolves birefringent boundary events, adds parked photons to the tallies
  (the only scatter-add) and refills free lanes with new photons while the
  chunk's launch quota lasts ("persistent lanes": lanes stay busy and only
  the last chunk drains).
- Random numbers: one xoshiro128+ generator per lane (Blackman & Vigna,
  "Scrambled linear pseudorandom number generators", ACM TOMS 47 (2021)),
  seeded once from the JAX key with threefry; threefry per step cost more
  than the whole transport step here.

Optional (radius[, azimuth], interaction-count) tally of lit-face exits
(``Static.tally_radial``/``tally_k`` > 0, ``tally_azimuth``, :func:`_tally_interactions`): a
static switch, so the plain walk is unchanged without it; with it a photon
reaching ``Params.k_max`` interactions stops (status ``TRUNCATED``) and its
weight is booked apart. Uniaxial optics are called in (n_o, Δn).

Boundary kinds: everything above is shared; what depends on the shape of
the medium is one object, ``Static.boundary``, with the hooks ``flight``
(free flight up to the boundary, in the step), ``resolve`` (boundary events
of parked lanes, at the flush), ``bin_values``/``extra_columns`` (resolved
tallies), ``init_record``/``record`` (optional per-exit records, None when
off) and ``launch`` (new photons; a boundary may resolve its own
events there). :data:`PLANES` (the default) is
the slab: it fills ``0 < z < thickness`` (``thickness`` may be ``inf``);
light arrives from ``z < 0`` and enters at the origin. The closed triangle
mesh is :class:`birefjax.montecarlo._mesh_boundary.MeshBoundary`.
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .._numerics import safe_div
from ..optics import fresnel_dielectric, refract_ordinary
from ..optics.exit import exit_direction, reflect_internal
from ..optics.fresnel import fresnel_exit
from ..optics.uniaxial import ray_direction
from ..scatter.phase import sample_hg_cos

# lane status codes
IDLE, ALIVE, LEFT_TOP, LEFT_BOTTOM, KILLED, AT_FACE, TRUNCATED = 0, 1, 2, 3, 4, 5, 6
# used by the mesh boundary only: waiting for a BVH query, travelling outside
# the medium, never hit the medium, left the medium by rounding (booked apart)
NEED_QUERY, OUTSIDE, MISSED, LEAKED = 7, 8, 9, 10
N_LANE_SUMS = 11  # R, R², T, T², A, A², R1, R1², T1, T1², roulette net gain
# with the interaction tally on: + truncated weight and its square
N_TALLY_LANE_SUMS = 2
N_HIST_COLUMNS = 4  # Σw, Σw², Σw·(k − k_lo), Σw·(k − k_lo)² per (r, k) bin


class Static(NamedTuple):
    """Settings that fix shapes and loop structure (hashable, jit-static)."""

    batch: int
    n_radial: int
    map_pixels: int
    birefringent: bool
    weight_threshold: float
    roulette_chance: float
    max_iterations: int
    flush_every: int
    fresnel_method: str  # birefringent exit: "exact" or "isotropic"
    # (radius, interaction-count) tally of lit-face exits: numbers of radial
    # and k bins; 0 = off (the walk is then exactly the plain one)
    tally_radial: int = 0
    tally_k: int = 0
    # with the tally on: far-face exits are tallied too (a second block of
    # tally_radial · tally_k rows after the lit face's); False = the plain
    # lit-face tally (the half-space tables' program, unchanged)
    tally_far: bool = False
    # with the tally on: azimuth bins of the lit-face exits over φ ∈ [0, π]
    # (φ = atan2(|y|, x), from the beam's plane of incidence towards +x,
    # folded in y); the radial index becomes ir · tally_azimuth + iφ
    # (0 = off: the radial tally, the normal-incidence tables' program)
    tally_azimuth: int = 0
    # the boundary kind (hashable; None = PLANES, the slab)
    boundary: object = None

    @property
    def geometry(self):
        return PLANES if self.boundary is None else self.boundary

    @property
    def tally(self) -> bool:
        return self.tally_radial > 0


class Params(NamedTuple):
    """Traced material/geometry values (changing them never recompiles)."""

    sigma_a: jnp.ndarray
    sigma_s: jnp.ndarray
    g: jnp.ndarray
    eta: jnp.ndarray  # n_slab / n_outside (isotropic boundary)
    thickness: jnp.ndarray  # mm, may be inf
    r_edges: jnp.ndarray  # (n_radial + 1,) mm
    map_half_width: jnp.ndarray  # mm
    # launch: mode 0 (o / isotropic) and mode 1 (e); wave normal and ray each
    launch_k: jnp.ndarray  # (2, 3)
    launch_s: jnp.ndarray  # (2, 3)
    launch_weight: jnp.ndarray  # () 1 − specular
    launch_p_e: jnp.ndarray  # () probability of entering as e (0 isotropic)
    # birefringent boundary (unused when isotropic)
    n_o: jnp.ndarray
    delta_n: jnp.ndarray  # Δn = n_e − n_o
    n_out: jnp.ndarray
    optic_axis: jnp.ndarray  # (3,) unit
    # interaction tally (None when off): radial edges (mm), integer k edges
    # (k_edges[0] ≥ 1) and K_max ≤ k_edges[-1]: a photon whose K_max-th
    # interaction happens is stopped and its weight booked as truncated
    tally_r_edges: jnp.ndarray | None = None
    tally_k_edges: jnp.ndarray | None = None
    k_max: jnp.ndarray | None = None  # () int32
    # traced arrays of a non-slab boundary kind (the mesh: BVH, source)
    boundary: object = None


class Lanes(NamedTuple):
    """Per-lane photon state (every array has leading axis ``batch``; the
    vectors are tuples of three arrays between flushes)."""

    pos: tuple  # (x, y, z), each (B,), mm
    k: tuple  # unit wave normal (= ray when isotropic / o), 3 × (B,)
    s: tuple  # unit ray (energy) direction, 3 × (B,); transport follows it
    is_e: jnp.ndarray  # (B,) bool, current mode
    w: jnp.ndarray  # (B,) packet weight
    status: jnp.ndarray  # (B,) int32 lane status code
    n_scatter: jnp.ndarray  # (B,) int32
    absorbed: jnp.ndarray  # (B,) weight absorbed by the current photon
    gain: jnp.ndarray  # (B,) roulette net gain since the last flush
    rng: jnp.ndarray  # (4, n_u·B) uint32 xoshiro128+ states
    extra: object = None  # per-lane state of the boundary kind (None: slab)


class Tallies(NamedTuple):
    """Per-chunk sums (reset every chunk; the host accumulates in float64).

    ``lane_sums``: per-lane columns (see ``N_LANE_SUMS``). Each photon leaves
    once, so the per-photon second moment of R or T is the sum of squared
    exit weights. ``bins``: (K, 2) sums of w and w² for
    [profile | single profile | map | single map | far-face map | dump].
    """

    lane_sums: jnp.ndarray
    bins: jnp.ndarray
    launched: jnp.ndarray  # () int32
    iterations: jnp.ndarray  # () int32
    # (tally_radial · tally_k + 1, N_HIST_COLUMNS) interaction tally, the
    # last row the dump; (1, N_HIST_COLUMNS) zeros when the tally is off
    hist: jnp.ndarray | None = None
    # exit records of the boundary kind (None: recording off; the mesh's
    # :class:`birefjax.montecarlo._mesh_boundary.ExitRecords`)
    record: object = None


def n_bins(static: Static) -> int:
    return static.geometry.n_bins(static)


def n_lane_sums(static: Static) -> int:
    return N_LANE_SUMS + (N_TALLY_LANE_SUMS if static.tally else 0) + static.geometry.n_extra_sums


def n_hist(static: Static) -> int:
    return (2 if static.tally_far else 1) * static.tally_radial * max(1, static.tally_azimuth) * static.tally_k + 1


# ---------------------------------------------------------------- RNG
def seed_rng(key, batch):
    """xoshiro128+ states from a JAX key (never the all-zero state)."""
    bits = jax.random.bits(key, (4, batch), jnp.uint32)
    return bits.at[0].set(bits[0] | jnp.uint32(1))


def _rotl(x, k):
    return (x << jnp.uint32(k)) | (x >> jnp.uint32(32 - k))


def _next_u32(st):
    s0, s1, s2, s3 = st[0], st[1], st[2], st[3]
    out = s0 + s3
    t = s1 << jnp.uint32(9)
    s2 = s2 ^ s0
    s3 = s3 ^ s1
    s1 = s1 ^ s2
    s0 = s0 ^ s3
    s2 = s2 ^ t
    s3 = _rotl(s3, 11)
    return jnp.stack([s0, s1, s2, s3]), out


def uniform(st, dtype):
    """One uniform in [0, 1) per lane: 24 bits (float32) or 53 bits (float64)."""
    st, a = _next_u32(st)
    if jnp.dtype(dtype).itemsize <= 4:
        return st, (a >> jnp.uint32(8)).astype(dtype) * jnp.asarray(2.0**-24, dtype)
    st, b = _next_u32(st)
    hi = (a >> jnp.uint32(5)).astype(dtype) * jnp.asarray(2.0**26, dtype)
    lo = (b >> jnp.uint32(6)).astype(dtype)
    return st, (hi + lo) * jnp.asarray(2.0**-53, dtype)


# ---------------------------------------------------------------- helpers
def rotate_direction(ux, uy, uz, cos_t, u_phi):
    r"""Turn unit directions (SoA) by polar angle θ and azimuth φ = 2π u_phi.

    Wang, Jacques & Zheng (1995), MCML eq. (3.24)–(3.25):
    $u_x' = \sin\theta(u_xu_z\cos\varphi - u_y\sin\varphi)/\sqrt{1-u_z^2} + u_x\cos\theta$,
    $u_y' = \sin\theta(u_yu_z\cos\varphi + u_x\sin\varphi)/\sqrt{1-u_z^2} + u_y\cos\theta$,
    $u_z' = -\sin\theta\cos\varphi\sqrt{1-u_z^2} + u_z\cos\theta$,
    with $\sqrt{1-u_z^2}$ taken as $\sqrt{u_x^2+u_y^2}$ and the polar case
    $|u_z| \to 1$ handled separately. Not renormalised here (a shared norm
    makes XLA recompute every component in every output fusion); the walk
    renormalises at each flush. Same
    distribution as :func:`birefjax.scatter.phase.sample_hg_direction` (tested)
    at a fraction of its cost in SoA form.
    """
    sin_t = jnp.sqrt(jnp.maximum((1 - cos_t) * (1 + cos_t), 0))
    cos_p, sin_p = cos_sin_2pi(u_phi)  # φ = 2π u_phi
    return _rotate(ux, uy, uz, cos_t, sin_t, cos_p, sin_p)


def _rotate(ux, uy, uz, cos_t, sin_t, cos_p, sin_p):
    """:func:`rotate_direction` with sin θ, cos φ and sin φ given."""
    rho2 = ux * ux + uy * uy
    polar = rho2 < 1e-12
    rho = jnp.sqrt(jnp.where(polar, jnp.ones_like(rho2), rho2))
    a = sin_t / rho
    nx = a * (ux * uz * cos_p - uy * sin_p) + ux * cos_t
    ny = a * (uy * uz * cos_p + ux * sin_p) + uy * cos_t
    nz = -sin_t * cos_p * rho + uz * cos_t
    sgn = jnp.where(uz >= 0, jnp.ones_like(uz), -jnp.ones_like(uz))
    nx = jnp.where(polar, sin_t * cos_p, nx)
    ny = jnp.where(polar, sin_t * sin_p, ny)
    nz = jnp.where(polar, sgn * cos_t, nz)
    return nx, ny, nz


_COS_TAYLOR = tuple((-1) ** k / math.factorial(2 * k) for k in range(8))
_SIN_TAYLOR = tuple((-1) ** k / math.factorial(2 * k + 1) for k in range(8))


def cos_sin_2pi(u):
    r"""``(cos 2πu, sin 2πu)`` for ``u`` in [0, 1) by quadrant reduction and
    Taylor polynomials of degree 14/15 on [0, π/2) (truncation error
    < 1e-10, below float32 rounding; Abramowitz & Stegun 4.3.65–66).
    XLA:CPU's ``cos``/``sin`` cost ≈25× a multiply-add here and dominated
    the step."""
    q = jnp.floor(4 * u)
    th = (4 * u - q) * (jnp.pi / 2)
    t2 = th * th
    c = jnp.zeros_like(t2)
    s = jnp.zeros_like(t2)
    for a, b in zip(_COS_TAYLOR[::-1], _SIN_TAYLOR[::-1], strict=True):
        c = c * t2 + a
        s = s * t2 + b
    s = s * th
    qi = q.astype(jnp.int32)
    cos_p = jnp.where(qi == 0, c, jnp.where(qi == 1, -s, jnp.where(qi == 2, -c, s)))
    sin_p = jnp.where(qi == 0, s, jnp.where(qi == 1, c, jnp.where(qi == 2, -s, -c)))
    return cos_p, sin_p


def _bin_index(static: Static, p: Params, x, y):
    """Flat tally indices of a lit-face exit at (x, y): (profile, map)."""
    nr, npx = static.n_radial, static.map_pixels
    dump = n_bins(static) - 1
    r = jnp.sqrt(x * x + y * y)
    ir = jnp.searchsorted(p.r_edges, r, side="right").astype(jnp.int32) - 1
    ir = jnp.where((ir >= 0) & (ir < nr), ir, dump)
    pix = 2 * p.map_half_width / npx
    ix = jnp.floor((x + p.map_half_width) / pix).astype(jnp.int32)
    iy = jnp.floor((y + p.map_half_width) / pix).astype(jnp.int32)
    inside = (ix >= 0) & (ix < npx) & (iy >= 0) & (iy < npx)
    im = jnp.where(inside, 2 * nr + iy * npx + ix, dump)
    return ir, im


def _unstack(a):
    return (a[0], a[1], a[2])


def init_lanes(static: Static, key, dtype) -> Lanes:
    b = static.batch
    z3 = jnp.zeros((3, b), dtype)
    return Lanes(
        pos=_unstack(z3), k=_unstack(z3.at[2].set(1)), s=_unstack(z3.at[2].set(1)),
        is_e=jnp.zeros((b,), bool), w=jnp.zeros((b,), dtype),
        status=jnp.zeros((b,), jnp.int32), n_scatter=jnp.zeros((b,), jnp.int32),
        absorbed=jnp.zeros((b,), dtype), gain=jnp.zeros((b,), dtype),
        rng=seed_rng(key, n_uniforms(static) * b),
        extra=static.geometry.init_extra(static, dtype),
    )


# ---------------------------------------------------------------- transport step
def n_uniforms(static: Static) -> int:
    """Uniforms per lane per transport step."""
    return 4 if static.birefringent else 3


def draw_block(static: Static, p: Params, rng, dtype):
    """Random variates for ``flush_every`` steps: a tuple of
    ``(flush_every, B)`` arrays (free path s = −ln(1 − ξ₀)/σt, the HG
    deflection cosine (:func:`birefjax.scatter.phase.sample_hg_cos`) and its
    sine, cos φ and sin φ of the azimuth φ = 2πξ₂, then u_mode when
    birefringent).

    Drawn in their own loop and stored: inside the step XLA would re-derive
    the integer generator chain in several fusions (measured ≈2× slower).
    ``rng`` is ``(4, n_u·B)``: one generator per lane and variable."""

    def body(st, _):
        st, u = uniform(st, dtype)
        u = u.reshape(n_uniforms(static), -1)
        # variates that depend on the draw only are computed here once: inside
        # the step every consumer fusion would recompute them (log, the HG
        # inversion, the azimuth polynomial); measured 40 → 32 ns per step
        # for the azimuth alone
        # 1 − ξ in (0, 1] is exact for 24/53-bit uniforms (log: 2× cheaper
        # than log1p on XLA:CPU)
        step = -jnp.log(1 - u[0]) / (p.sigma_a + p.sigma_s)
        cos_t = sample_hg_cos(u[1], p.g)
        sin_t = jnp.sqrt(jnp.maximum((1 - cos_t) * (1 + cos_t), 0))
        cos_p, sin_p = cos_sin_2pi(u[2])
        return st, (step, cos_t, sin_t, cos_p, sin_p, *(u[i] for i in range(3, u.shape[0])))

    return jax.lax.scan(body, rng, None, length=static.flush_every)


def _step(static: Static, p: Params, L: Lanes, u) -> Lanes:
    """One free flight + interaction for every alive lane (element-wise);
    ``u`` holds this step's variates (see :func:`draw_block`). The flight
    up to the boundary is the boundary kind's; the interaction is shared."""
    L, interact = static.geometry.flight(static, p, L, u[0])
    return _interact(static, p, L, interact, u)


def _interact(static: Static, p: Params, L: Lanes, interact, u) -> Lanes:
    """Absorption by weight and scattering at the lanes ``interact`` (the
    photon has flown its free path and is still inside the medium)."""
    sigma_t = p.sigma_a + p.sigma_s
    albedo = safe_div(p.sigma_s, sigma_t, 0.0)
    _, cos_t, sin_t, cos_p, sin_p = u[:5]
    if static.birefringent:
        u_mode = u[5]
    sx, sy, sz = L.s[0], L.s[1], L.s[2]
    kx, ky, kz = L.k[0], L.k[1], L.k[2]
    status = L.status

    # interaction: absorption by weight, HG scattering of the wave normal
    w = L.w
    w_new = w * albedo
    absorbed = L.absorbed + jnp.where(interact, w - w_new, 0)
    w = jnp.where(interact, w_new, w)
    nx, ny, nz = _rotate(kx, ky, kz, cos_t, sin_t, cos_p, sin_p)
    kx = jnp.where(interact, nx, kx)
    ky = jnp.where(interact, ny, ky)
    kz = jnp.where(interact, nz, kz)
    n_sc = L.n_scatter + interact.astype(jnp.int32)
    if static.tally:
        # K_max reached: the photon stops, its weight is booked as truncated
        status = jnp.where(interact & (n_sc >= p.k_max), TRUNCATED, status)
    is_e = L.is_e
    if static.birefringent:
        # unpolarised re-emission: o or e with probability ½ each; the e ray
        # follows from the sampled wave normal, ŝ ∝ n_o² k̂ + Δ(k̂·ĉ)ĉ
        is_e = jnp.where(interact, u_mode < 0.5, is_e)
        k3 = jnp.stack([kx, ky, kz])
        # (vmap would map a keyword argument over its axis 0: close over the medium)
        s_e = jax.vmap(lambda k: ray_direction(k, p.optic_axis, p.n_o, delta_n=p.delta_n), in_axes=1, out_axes=1)(k3)
        s_new = jnp.where(is_e[None], s_e, k3)
        sx = jnp.where(interact, s_new[0], sx)
        sy = jnp.where(interact, s_new[1], sy)
        sz = jnp.where(interact, s_new[2], sz)
    else:
        sx = jnp.where(interact, kx, sx)
        sy = jnp.where(interact, ky, sy)
        sz = jnp.where(interact, kz, sz)

    return L._replace(k=(kx, ky, kz), s=(sx, sy, sz), is_e=is_e, w=w, status=status, n_scatter=n_sc, absorbed=absorbed)


def _roulette(static: Static, L: Lanes) -> Lanes:
    """Russian roulette on light packets, applied at each flush (unbiased
    whenever it is applied): a packet below ``weight_threshold`` survives
    with probability ``roulette_chance`` and its weight is divided by it;
    the net weight created/destroyed is kept in ``gain``."""
    rng, u = uniform(L.rng, L.w.dtype)
    u = u[: L.w.shape[0]]
    w = L.w
    small = (L.status == ALIVE) & (w < static.weight_threshold)
    survive = u < static.roulette_chance
    w_rr = jnp.where(survive, w / static.roulette_chance, jnp.zeros_like(w))
    gain = jnp.where(small, w_rr - w, 0)
    return L._replace(
        w=jnp.where(small, w_rr, w),
        status=jnp.where(small & ~survive, KILLED, L.status),
        gain=L.gain + gain,
        rng=rng,
    )


# ---------------------------------------------------------------- flush
def face_event(static: Static, p: Params, s, is_e, n_out, u):
    """An internal ray ``s`` (3, B) of mode ``is_e`` meets a face of outward
    unit normal ``n_out`` (3, B); ``u`` (B,) uniforms decide its fate.

    Isotropic face: reflected (mirror) with the unpolarised Fresnel
    probability (TIR included), otherwise transmitted with the whole weight.
    Birefringent face: the internal o/e wave is transmitted with probability T
    and reflected into the internal o or e wave with probabilities R_o, R_e
    (:func:`birefjax.optics.fresnel.fresnel_exit`, T + R_o + R_e = 1); the
    reflected wave keeps the tangential index vector
    (:func:`birefjax.optics.exit.reflect_internal`).

    Returns ``(transmit, k_reflected, s_reflected, is_e_reflected, d_out)``,
    ``d_out`` the refracted direction outside (unit; used by boundaries that
    trace light on outside, dead code otherwise).
    """
    dtype = s.dtype
    one = jnp.ones((), dtype)
    cos_n = jnp.sum(s * n_out, axis=0)
    if not static.birefringent:
        fr = fresnel_dielectric(jnp.abs(cos_n), p.eta, one).R
        transmit = ~(u < fr)
        mirror = s - 2 * cos_n[None] * n_out
        d_out = jax.vmap(lambda r, n: refract_ordinary(r, n, p.eta, one).direction, in_axes=(1, 1), out_axes=1)(s, n_out)
        return transmit, mirror, mirror, is_e, d_out
    c, n_o, dn = p.optic_axis, p.n_o, p.delta_n

    def fx(mode):
        f = lambda r, n: fresnel_exit(r, n, c, n_o, None, p.n_out, mode, delta_n=dn, method=static.fresnel_method)
        return jax.vmap(f, in_axes=(1, 1))(s, n_out)

    fo, fe = fx("o"), fx("e")
    T = jnp.where(is_e, fe.T, fo.T)
    R_o = jnp.where(is_e, fe.R_o, fo.R_o)
    transmit = u < T
    to_o = ~transmit & (u < T + R_o)

    def refl(mode_in, mode_out):
        f = lambda r, n: reflect_internal(r, n, c, n_o, mode_in=mode_in, mode_out=mode_out, delta_n=dn)
        out = jax.vmap(f, in_axes=(1, 1))(s, n_out)
        return out.wave_normal.T, out.ray.T

    k_in_o = jnp.where(is_e[None], refl("e", "o")[0], refl("o", "o")[0])
    k_in_e, s_in_e = (
        jnp.where(is_e[None], a, b) for a, b in zip(refl("e", "e"), refl("o", "e"), strict=True)
    )
    k_new = jnp.where(to_o[None], k_in_o, k_in_e)
    s_new = jnp.where(to_o[None], k_in_o, s_in_e)

    def out_dir(mode):
        f = lambda r, n: exit_direction(r, n, c, n_o, None, p.n_out, mode, delta_n=dn).direction
        return jax.vmap(f, in_axes=(1, 1), out_axes=1)(s, n_out)

    d_out = jnp.where(is_e[None], out_dir("e"), out_dir("o"))
    return transmit, k_new, s_new, ~to_o, d_out


def _flush(static: Static, p: Params, L: Lanes, t: Tallies, quota) -> tuple[Lanes, Tallies]:
    """Resolve parked lanes, add them to the tallies, launch new photons."""
    geo = static.geometry
    # the step keeps vectors as 3 separate (B,) arrays (XLA:CPU emits
    # scalar code for fused (3, B) concatenations); stack them here, and
    # renormalise the directions against rounding drift of the steps
    unit = lambda v: v / jnp.sqrt(jnp.sum(v * v, axis=0, keepdims=True))
    L = L._replace(pos=jnp.stack(L.pos), k=unit(jnp.stack(L.k)), s=unit(jnp.stack(L.s)))
    L = _roulette(static, geo.resolve(static, p, L))
    st = L.status
    top = st == LEFT_TOP
    bot = st == LEFT_BOTTOM
    truncated = st == TRUNCATED
    ended = top | bot | (st == KILLED) | truncated | (st == MISSED) | (st == LEAKED)
    once = L.n_scatter == 1
    r_w = jnp.where(top, L.w, 0)
    t_w = jnp.where(bot, L.w, 0)
    r1 = jnp.where(once, r_w, 0)
    t1 = jnp.where(once, t_w, 0)
    a = jnp.where(ended, L.absorbed, 0)
    cols = [r_w, r_w * r_w, t_w, t_w * t_w, a, a * a, r1, r1 * r1, t1, t1 * t1, L.gain]
    hist = t.hist
    if static.tally:
        tr_w = jnp.where(truncated, L.w, 0)
        cols += [tr_w, tr_w * tr_w]
        if static.tally_far:
            hist = _tally_both_faces(static, p, L, top, bot, r_w, t_w, hist)
        else:
            hist = _tally_interactions(static, p, L, top, r_w, hist)
    cols += geo.extra_columns(static, p, L)
    lane_sums = t.lane_sums + jnp.stack(cols, axis=1)
    idx, wv = geo.bin_values(static, p, L, top, bot, once, r_w, t_w)
    bins = t.bins.at[idx].add(jnp.stack([wv, wv * wv], axis=1), mode="drop")
    record = geo.record(static, p, L, t.record)

    # launch new photons into free lanes while the quota lasts
    free = ended | (st == IDLE)
    rank = jnp.cumsum(free, dtype=jnp.int32) - 1
    launch = free & (rank < quota - t.launched)
    L = L._replace(
        w=jnp.where(launch, p.launch_weight, jnp.where(ended, 0, L.w)),
        status=jnp.where(launch, ALIVE, jnp.where(ended, IDLE, st)),
        n_scatter=jnp.where(launch, 0, L.n_scatter),
        absorbed=jnp.where(launch | ended, 0, L.absorbed),
        gain=jnp.zeros_like(L.gain),
    )
    L = geo.launch(static, p, L, launch)
    L = L._replace(pos=_unstack(L.pos), k=_unstack(L.k), s=_unstack(L.s))
    t = Tallies(lane_sums, bins, t.launched + jnp.sum(launch, dtype=jnp.int32), t.iterations, hist, record)
    return L, t


class _Planes:
    """The slab's boundary: the planes ``z = 0`` (lit face) and
    ``z = thickness``; exits through them are LEFT_TOP / LEFT_BOTTOM.

    Bins: [profile | single profile | map | single map | far-face map | dump]."""

    n_extra_sums = 0

    def n_bins(self, static: Static) -> int:
        return 2 * static.n_radial + 3 * static.map_pixels**2 + 1

    def init_extra(self, static: Static, dtype):
        return None

    def flight(self, static: Static, p: Params, L: Lanes, step):
        """Free path ``step`` along the ray ŝ, stopped at a face (parked
        AT_FACE: face events are resolved in the flush, rare, which keeps the
        step cheap). Returns the lanes and the mask of lanes that interact."""
        one = jnp.ones((), L.w.dtype)
        alive = L.status == ALIVE
        x, y, z = L.pos
        sx, sy, sz = L.s
        up = sz < 0
        down = sz > 0
        sz_safe = jnp.where(up | down, sz, one)
        dist = jnp.where(up, -z / sz_safe, jnp.where(down, (p.thickness - z) / sz_safe, jnp.inf))
        hit = alive & (step >= dist)
        move = jnp.where(alive, jnp.where(hit, dist, step), 0)
        x = x + move * sx
        y = y + move * sy
        z_face = jnp.where(up, jnp.zeros_like(z), jnp.broadcast_to(p.thickness, z.shape))
        z = jnp.where(hit, z_face, z + move * sz)
        status = jnp.where(hit, AT_FACE, L.status)
        return L._replace(pos=(x, y, z), status=status), alive & ~hit

    def resolve(self, static: Static, p: Params, L: Lanes) -> Lanes:
        """Face events of parked lanes (status AT_FACE): :func:`face_event`
        with the outward normal ∓ẑ of the lit / far face."""
        at_face = L.status == AT_FACE
        top = L.s[2] < 0
        rng, u = uniform(L.rng, L.w.dtype)
        u = u[: L.w.shape[0]]
        zero = jnp.zeros_like(L.w)
        n_out = jnp.stack([zero, zero, jnp.where(top, -1.0, 1.0).astype(zero.dtype)])
        transmit, k_new, s_new, is_e_new, _ = face_event(static, p, L.s, L.is_e, n_out, u)
        reflect = at_face & ~transmit
        status = jnp.where(at_face & transmit, jnp.where(top, LEFT_TOP, LEFT_BOTTOM), L.status)
        status = jnp.where(reflect, ALIVE, status)
        return L._replace(
            k=jnp.where(reflect[None], k_new, L.k),
            s=jnp.where(reflect[None], s_new, L.s),
            is_e=jnp.where(reflect, is_e_new, L.is_e),
            status=status,
            rng=rng,
        )

    def extra_columns(self, static: Static, p: Params, L: Lanes) -> list:
        return []

    def init_record(self, static: Static, dtype):
        return None

    def record(self, static: Static, p: Params, L: Lanes, record):
        """Exit records of this flush (the slab records none)."""
        return record

    def bin_values(self, static: Static, p: Params, L: Lanes, top, bot, once, r_w, t_w):
        """Flat bin indices and weights of this flush's exits."""
        nr, npx = static.n_radial, static.map_pixels
        dump = n_bins(static) - 1
        ir, im = _bin_index(static, p, L.pos[0], L.pos[1])
        ir = jnp.where(top, ir, dump)
        im = jnp.where(top, im, dump)
        ir1 = jnp.where(once & (ir != dump), ir + nr, dump)
        im1 = jnp.where(once & (im != dump), im + npx * npx, dump)
        _, it = _bin_index(static, p, L.pos[0], L.pos[1])
        it = jnp.where(bot & (it != dump), it + 2 * npx * npx, dump)
        return jnp.concatenate([ir, ir1, im, im1, it]), jnp.concatenate([r_w, r_w, r_w, r_w, t_w])

    def launch(self, static: Static, p: Params, L: Lanes, launch) -> Lanes:
        """New photons at the origin, refracted into mode o or e (the
        deterministic specular reflection is booked by the caller)."""
        rng = L.rng
        if static.birefringent:
            rng, u = uniform(rng, L.w.dtype)
            enter_e = u[: launch.shape[0]] < p.launch_p_e
        else:
            enter_e = jnp.zeros_like(launch)
        mode = enter_e.astype(jnp.int32)
        lw = launch[None]
        return L._replace(
            pos=jnp.where(lw, jnp.zeros_like(L.pos), L.pos),
            k=jnp.where(lw, p.launch_k[mode].T, L.k),
            s=jnp.where(lw, p.launch_s[mode].T, L.s),
            is_e=jnp.where(launch, enter_e, L.is_e),
            rng=rng,
        )


PLANES = _Planes()


def _tally_interactions(static: Static, p: Params, L: Lanes, top, r_w, hist):
    """Add lit-face exits to the (radius, interaction count k) tally: per bin
    Σw, Σw², Σw·(k − k_lo) and Σw·(k − k_lo)² (offsets from the bin's lower
    edge k_lo keep the float32 sums of squares well conditioned)."""
    dtype = L.w.dtype
    dump = n_hist(static) - 1
    r = jnp.sqrt(L.pos[0] * L.pos[0] + L.pos[1] * L.pos[1])
    ir = jnp.searchsorted(p.tally_r_edges, r, side="right").astype(jnp.int32) - 1
    k = L.n_scatter
    ik = jnp.searchsorted(p.tally_k_edges, k, side="right").astype(jnp.int32) - 1
    ok = top & (ir >= 0) & (ir < static.tally_radial) & (ik >= 0) & (ik < static.tally_k)
    if static.tally_azimuth:  # (radius, azimuth) cell of the exit, φ = atan2(|y|, x) ∈ [0, π]
        na = static.tally_azimuth
        phi = jnp.arctan2(jnp.abs(L.pos[1]), L.pos[0])
        ia = jnp.clip(jnp.floor(phi * (na / math.pi)).astype(jnp.int32), 0, na - 1)
        ir = ir * na + ia
    idx = jnp.where(ok, ir * static.tally_k + ik, dump)
    dk = (k - p.tally_k_edges[jnp.clip(ik, 0, static.tally_k)]).astype(dtype)
    vals = jnp.stack([r_w, r_w * r_w, r_w * dk, r_w * dk * dk], axis=1)
    return hist.at[idx].add(vals, mode="drop")


def _tally_both_faces(static: Static, p: Params, L: Lanes, top, bot, r_w, t_w, hist):
    """:func:`_tally_interactions` for exits through either face
    (``Static.tally_far``): lit-face exits in rows ``[0, n_r·n_k)``, far-face
    exits (radius from the beam's axis on the far face) in rows
    ``[n_r·n_k, 2·n_r·n_k)``; one scatter-add (a lane leaves through one face)."""
    dtype = L.w.dtype
    dump = n_hist(static) - 1
    block = static.tally_radial * static.tally_k
    r = jnp.sqrt(L.pos[0] * L.pos[0] + L.pos[1] * L.pos[1])
    ir = jnp.searchsorted(p.tally_r_edges, r, side="right").astype(jnp.int32) - 1
    k = L.n_scatter
    ik = jnp.searchsorted(p.tally_k_edges, k, side="right").astype(jnp.int32) - 1
    ok = (top | bot) & (ir >= 0) & (ir < static.tally_radial) & (ik >= 0) & (ik < static.tally_k)
    idx = jnp.where(ok, ir * static.tally_k + ik + jnp.where(bot, block, 0), dump)
    w = jnp.where(top, r_w, t_w)
    dk = (k - p.tally_k_edges[jnp.clip(ik, 0, static.tally_k)]).astype(dtype)
    vals = jnp.stack([w, w * w, w * dk, w * dk * dk], axis=1)
    return hist.at[idx].add(vals, mode="drop")


def run_chunk(static: Static, p: Params, lanes: Lanes, quota):
    """Advance the lanes until ``quota`` new photons have been launched
    (``quota = 0``: until every lane is idle and flushed), or
    ``max_iterations`` transport steps. Returns ``(lanes, tallies)``.
    Lanes carry their own random state, so the result depends only on the
    seed key and the static settings."""
    dtype = lanes.w.dtype
    b = static.batch
    tallies = Tallies(
        lane_sums=jnp.zeros((b, n_lane_sums(static)), dtype),
        bins=jnp.zeros((n_bins(static), 2), dtype),
        launched=jnp.zeros((), jnp.int32),
        iterations=jnp.zeros((), jnp.int32),
        hist=jnp.zeros((n_hist(static), N_HIST_COLUMNS), dtype) if static.tally else None,
        record=static.geometry.init_record(static, dtype),
    )

    def cond(carry):
        L, t = carry
        more = jnp.where(quota > 0, t.launched < quota, jnp.any(L.status != IDLE))
        return more & (t.iterations < static.max_iterations)

    def body(carry):
        L, t = carry
        L, t = _flush(static, p, L, t, quota)
        rng, u = draw_block(static, p, L.rng, dtype)
        L = jax.lax.fori_loop(
            0, static.flush_every, lambda i, L: _step(static, p, L, tuple(a[i] for a in u)), L._replace(rng=rng)
        )
        return L, t._replace(iterations=t.iterations + static.flush_every)

    return jax.lax.while_loop(cond, body, (lanes, tallies))
