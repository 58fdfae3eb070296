r"""Perturbation Monte Carlo replay of the mesh walk: a transport-exact
forward model of a known mesh under a known light, for any (σa, σs) near a
recorded one.

The walk (:func:`birefjax.montecarlo.simulate_mesh`) is run once at
(σa₀, σs₀) with ``record=True``: every outward crossing of the surface (the
events its ``face_exitance`` tally books) is kept as a row — face f, the
photon's interaction count k and path length L inside the medium since its
launch (over all its earlier exits and re-entries), and the booked weight w.
For another (σa, σs) with the same g, indices and optic axis, the row's
weight becomes

$$w' = w\,\Big(\frac{\sigma_s}{\sigma_{s0}}\Big)^{k}\,
       e^{-(\sigma_t - \sigma_{t0})L},\qquad \sigma_t = \sigma_a + \sigma_s$$

(perturbation Monte Carlo: Hayakawa, Spanier, Bevilacqua et al., *Opt.
Lett.* 26, 1335 (2001); MCX's photon replay uses the same ratio). Why it is
exact for this walk (``papers/replay.md``): a history with k interactions
and in-medium path L has probability density σt₀^k e^{−σt₀L} × (terms that
do not depend on σ: phase function, o/e choices, Fresnel choices, the
geometry), and the walk books the weight (σs₀/σt₀)^k × (roulette factors),
so density × weight = σs₀^k e^{−σt₀L} × C. The ratio above turns it into
σs^k e^{−σtL} × C, the same product of the walk run at (σa, σs). Flights cut
at a safe-ball rim or a face contribute their survival e^{−σt₀ s} and no
σt₀ factor, which is why L sums every flown segment and k counts the
interactions only. Roulette (survive with p, weight /p) is unbiased for
any rule that looks at the past only, and it does: its factors stay in w.
Birefringent media: σa and σs are the same for the o- and e-waves, so the
density has the same form (the ray's path length in L) and the same law
holds; the o/e and Fresnel choices do not depend on σ.

The estimate is unbiased at every (σa, σs); its variance grows away from
σ₀ (:func:`effective_sample_size`). Several records at different σs₀
(nodes) can be given as a list: each query uses the node with the largest
effective sample size of its re-weighted rows (see
:func:`replay_face_exitance`).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..errors import InputError
from .record import (
    WalkRecord,
    _check_compatible,
    load_walk_record,
    merge_walk_records,
    save_walk_record,
)

__all__ = [
    "ReplayGroupModel",
    "ReplayImageModel",
    "WalkRecord",
    "effective_sample_size",
    "load_walk_record",
    "merge_walk_records",
    "record_mesh_walk",
    "replay_face_exitance",
    "save_walk_record",
]

def record_mesh_walk(key, mesh, medium, *, n_photons, source, record=True, **kwargs):
    """Run :func:`birefjax.montecarlo.simulate_mesh` once with recording on.

    ``record``: True (buffer of ``2·chunk_photons + batch`` rows per lane set
    and chunk) or a buffer size; other keywords as :func:`simulate_mesh`.
    Returns ``(MeshResult, WalkRecord)``; the MeshResult is bitwise the one
    ``simulate_mesh`` gives without recording. The record's provenance holds
    the settings, the key and the mesh's hash."""
    from .mesh import simulate_mesh

    if record is False or record is None:
        raise ValueError("record_mesh_walk: record must be True or a positive buffer size")
    return simulate_mesh(key, mesh, medium, n_photons=n_photons, source=source, record=record, **kwargs)


# ---------------------------------------------------------------- re-weighting
def _contributions(record: WalkRecord, sigma_a, sigma_s, part):
    r"""Re-weighted rows $w (\sigma_s/\sigma_{s0})^k e^{-(\sigma_t-\sigma_{t0})L}$
    (exactly w at σ₀), zero outside ``part``; in the record's dtype."""
    dtype = jnp.asarray(record.weight).dtype  # the record's (the walk's) precision
    w = jnp.asarray(record.weight, dtype)
    k = jnp.asarray(record.k)
    L = jnp.asarray(record.path_length, dtype)
    sa, ss = jnp.asarray(sigma_a, dtype), jnp.asarray(sigma_s, dtype)
    d_st = (sa + ss) - jnp.asarray(record.sigma_a0 + record.sigma_s0, dtype)
    log_ratio = jnp.log(ss / jnp.asarray(record.sigma_s0, dtype))
    # k = 0 rows (no interaction) do not depend on σs: keep 0·log out of it
    expo = jnp.where(k > 0, k.astype(dtype) * log_ratio, 0) - d_st * L
    c = w * jnp.exp(expo)
    if part == "single":
        c = jnp.where(k == 1, c, 0)
    elif part == "multiple":
        c = jnp.where(k == 1, 0, c)
    elif part != "all":
        raise ValueError(f"part must be 'all', 'single' or 'multiple', got {part!r}")
    return c


def _face_moments(record, c):
    face = jnp.asarray(record.face)
    F = record.n_faces
    s1 = jax.ops.segment_sum(c, face, num_segments=F)
    s2 = jax.ops.segment_sum(c * c, face, num_segments=F)
    return s1, s2


def _one_node(record: WalkRecord, sigma_a, sigma_s, face_areas, part):
    c = _contributions(record, sigma_a, sigma_s, part)
    s1, s2 = _face_moments(record, c)
    n = record.n_photons
    area = jnp.asarray(record.face_areas if face_areas is None else face_areas, c.dtype)
    unit = record.scale / area
    mean = s1 / n
    # the walk's own per-photon estimate (MeshResult's stderr): each crossing one sample
    var = jnp.maximum(s2 / n - mean * mean, 0) * n / max(n - 1, 1) / n
    total = jnp.sum(c)
    ess = total * total / jnp.maximum(jnp.sum(c * c), jnp.finfo(c.dtype).tiny)
    return unit * mean, unit * unit * var, ess


def _as_nodes(records):
    if isinstance(records, WalkRecord):
        return [records]
    nodes = list(records)
    if not nodes or not all(isinstance(r, WalkRecord) for r in nodes):
        raise InputError("records: expected a WalkRecord or a non-empty list of them")
    _check_compatible(nodes, what="replay")
    return nodes


def replay_face_exitance(records, sigma_a, sigma_s, *, face_areas=None, part="all"):
    r"""Face exitance of the recorded walk re-weighted to (σa, σs).

    $E_f = \frac{\text{scale}}{n\,A_f}\sum_{i\in f} w_i
    (\sigma_s/\sigma_{s0})^{k_i} e^{-(\sigma_t-\sigma_{t0})L_i}$
    (module docstring; Hayakawa et al., Opt. Lett. 26, 1335 (2001)), in the
    units of ``MeshResult.face_exitance`` (equal to it, to rounding, at
    σ₀). Jittable; differentiable in ``sigma_a``, ``sigma_s`` (σs > 0;
    scalars, mm⁻¹).

    - ``records``: a :class:`WalkRecord`, or a list of records of one mesh,
      source, g and indices at different (σa₀, σs₀) (nodes). Each query uses
      the node whose re-weighted rows have the largest effective sample size
      (:func:`effective_sample_size`, all faces): its relative variance of
      the total exitance is ≈ 1/ESS, so this picks the least noisy node.
      Nodes are not mixed: a multiple-importance combination would need each
      node's roulette survival probabilities of every path, which the walk
      does not record (roulette decisions depend on the weights, so on σ₀).
    - ``face_areas``: (F,) mm² (default: the record's).
    - ``part``: ``"all"`` (``face_exitance``), ``"single"`` (k = 1,
      ``single_face_exitance``) or ``"multiple"`` (k ≠ 1).

    **Returns:** ``(exitance (F,), variance (F,))``: variance = the squared
    standard error of each face's value, as the walk computes its own (the
    per-photon sample variance of the re-weighted rows / n, each crossing a
    sample).
    """
    nodes = _as_nodes(records)
    outs = [_one_node(r, sigma_a, sigma_s, face_areas, part) for r in nodes]
    if len(outs) == 1:
        return outs[0][0], outs[0][1]
    best = jnp.argmax(jnp.stack([o[2] for o in outs]))
    pick = lambda j: jnp.stack([o[j] for o in outs])[best]
    return pick(0), pick(1)


def effective_sample_size(records, sigma_a, sigma_s, *, part="all"):
    r"""Kish effective sample size of the re-weighted rows,
    $(\sum c_i)^2 / \sum c_i^2$, per face ``(F,)`` and over all faces ``()``
    (for a list of nodes: of the node :func:`replay_face_exitance` uses).
    Its ratio to the value at σ₀ shows how far the variance has grown; at
    ESS → a few the replay says little."""
    nodes = _as_nodes(records)
    res = []
    for r in nodes:
        c = _contributions(r, sigma_a, sigma_s, part)
        s1, s2 = _face_moments(r, c)
        per = s1 * s1 / jnp.maximum(s2, jnp.finfo(c.dtype).tiny)
        tot = jnp.sum(c) ** 2 / jnp.maximum(jnp.sum(c * c), jnp.finfo(c.dtype).tiny)
        res.append((per, tot))
    if len(res) == 1:
        return res[0]
    best = jnp.argmax(jnp.stack([t for _, t in res]))
    return jnp.stack([p for p, _ in res])[best], jnp.stack([t for _, t in res])[best]


# ---------------------------------------------------------------- camera image
class ReplayImageModel(eqx.Module):
    """A camera image of the replayed walk: ``law · E_f(σa, σs)[face]``.

    ``face`` (H, W) int (−1: no mesh) and ``law`` (H, W) = T(ω_view; n_s) /
    (π c(n_f)) are the arrays of :func:`birefjax.render.truth.truth_view`
    (:meth:`from_truth_view`), so the image is the truth image of the
    re-weighted exitance (same units as ``TruthView.radiance``). ``records``:
    one record or node list (:func:`replay_face_exitance`).

    ``render(medium)`` is the forward protocol of ``birefjax.fit.fit_image``
    (``forward=``): traceable in ``medium.sigma_a`` and ``medium.sigma_s``
    (= σs′/(1 − g)), per channel (each channel re-weights the same record).
    g, n_o, Δn and n_outside must equal the recorded ones (an error, also
    under ``jit``, through :func:`equinox.error_if`): the record is a walk at
    that g and those indices, and the law was computed with them.
    """

    records: tuple
    face: np.ndarray
    law: np.ndarray
    part: str = eqx.field(static=True, default="all")

    def __init__(self, records, face, law, part="all"):
        self.records = tuple(_as_nodes(records))
        face = np.asarray(face)
        law = np.asarray(law, np.float64)
        if face.shape != law.shape or face.ndim != 2:
            raise InputError("ReplayImageModel: face and law must be (H, W) arrays of one shape")
        if np.any(face >= self.records[0].n_faces):
            raise InputError("ReplayImageModel: face index beyond the record's faces (another mesh?)")
        self.face = face.astype(np.int32)
        self.law = law
        self.part = part

    @classmethod
    def from_truth_view(cls, records, view, part="all"):
        """From a :class:`birefjax.render.truth.TruthView` (its ``face`` and
        ``law`` arrays; any object with those attributes)."""
        return cls(records, view.face, view.law, part=part)

    @property
    def shape(self):
        return self.face.shape

    def face_exitance(self, medium):
        """(ch, F) exitance and variance per channel of ``medium``."""
        return _replay_channels(self.records, medium, self.part, "ReplayImageModel")

    def _image(self, per_face, law):
        m = self.face >= 0  # jnp, not np: inside a fit the module's arrays are traced (fit_image passes it as an argument)
        fi = jnp.clip(self.face, 0, None)
        vals = per_face.T[fi]  # (H, W, ch)
        return jnp.where(m[..., None], jnp.asarray(law, vals.dtype)[..., None] * vals, 0)

    def render(self, medium):
        """(H, W, ch) image of the re-weighted walk for ``medium``."""
        E, _ = self.face_exitance(medium)
        return self._image(E, self.law)

    def variance(self, medium):
        """(H, W, ch) variance of :meth:`render` (the face tallies' squared
        standard errors through the law; pixels of one face are correlated)."""
        _, V = self.face_exitance(medium)
        return self._image(V, self.law**2)


def _checked(records, medium, who):
    """``medium.sigma_a``, with g, n_o, Δn and n_outside checked against the
    record's (an :class:`InputError` when concrete, ``equinox.error_if`` under ``jit``)."""
    r0 = records[0]
    x = jnp.asarray(medium.sigma_a)
    for name in ("g", "n_o", "delta_n", "n_outside"):
        v = jnp.asarray(getattr(medium, name))
        ref = getattr(r0, name)
        tol = 1e-6 * max(abs(ref), 1.0)
        try:
            bad = bool(np.any(np.abs(np.asarray(v, np.float64) - ref) > tol))
        except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
            x = eqx.error_if(x, jnp.any(jnp.abs(v - ref) > tol), f"{who}: medium.{name} differs from the recorded {ref}")
            continue
        if bad:
            raise InputError(f"{who}: medium.{name} = {np.asarray(v)} but the record was walked at {ref}; "
                             "the replay re-weights σa and σs only (record another walk)")
    return x


def _replay_channels(records, medium, part, who):
    """(ch, F) replayed exitance and variance, one re-weighting of the same
    record per channel of ``medium``."""
    sa = _checked(records, medium, who)
    ss = jnp.asarray(medium.sigma_s)
    sa, ss = jnp.broadcast_arrays(jnp.atleast_1d(sa), jnp.atleast_1d(ss))
    f = lambda a, s: replay_face_exitance(records, a, s, part=part)
    return jax.vmap(f)(sa.reshape(-1), ss.reshape(-1))


class ReplayGroupModel(eqx.Module):
    r"""The replayed walk's power per face group, $P_g = \sum_{f \in g} E_f(\sigma_a, \sigma_s) A_f$
    (mm² per unit light irradiance for a directional light), as a ``(G, 1,
    ch)`` "image": the forward protocol of ``birefjax.fit.fit_image``
    (``forward=``), for data binned the same way (e.g. a mesh-MC truth's
    ``face_exitance`` by :func:`birefjax.render.truth.face_groups`).

    Why groups: a face's tally of a few crossings is far from Gaussian, and
    a per-pixel χ² with σ from such tallies is biased (papers/fit-image.md:
    3–27 % on the sphere at ≈ 24 crossings per face); a group of many faces
    has hundreds. ``variance`` is Σ_f V_f A_f² (faces independent: each
    crossing one sample, as :func:`replay_face_exitance`). ``groups`` ``(F,)``
    int in [0, ``n_groups``); g, n_o, Δn, n_outside must equal the recorded
    ones (as :class:`ReplayImageModel`)."""

    records: tuple
    groups: np.ndarray
    areas: np.ndarray
    n_groups: int = eqx.field(static=True)
    part: str = eqx.field(static=True, default="all")

    def __init__(self, records, groups, n_groups, *, areas=None, part="all"):
        self.records = tuple(_as_nodes(records))
        groups = np.asarray(groups)
        F = self.records[0].n_faces
        if groups.shape != (F,) or groups.min() < 0 or groups.max() >= n_groups:
            raise InputError(f"ReplayGroupModel: groups must be ({F},) ints in [0, {n_groups})")
        self.groups = groups.astype(np.int32)
        self.areas = np.asarray(self.records[0].face_areas if areas is None else areas, np.float64)
        self.n_groups = int(n_groups)
        self.part = part

    def _sum(self, per_face, w):
        # per_face (ch, F) → (G, 1, ch)
        seg = jax.vmap(lambda v: jax.ops.segment_sum(v * jnp.asarray(w, v.dtype), self.groups, num_segments=self.n_groups))
        return seg(per_face).T[:, None, :]

    def render(self, medium):
        """(G, 1, ch) power per group for ``medium``."""
        E, _ = _replay_channels(self.records, medium, self.part, "ReplayGroupModel")
        return self._sum(E, self.areas)

    def variance(self, medium):
        """(G, 1, ch) variance of :meth:`render`."""
        _, V = _replay_channels(self.records, medium, self.part, "ReplayGroupModel")
        return self._sum(V, self.areas**2)
