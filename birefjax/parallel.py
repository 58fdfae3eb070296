"""Work split over devices and hosts with JAX's own SPMD machinery.

The batched entry points (:func:`birefjax.fit.fit_profiles`,
:func:`birefjax.montecarlo.simulate_slab` and the profile tables built on it,
:func:`birefjax.render.render_image`'s shading and gather,
:func:`birefjax.render.gather_tree`'s interaction lists) take
``devices=None`` and split their batch axis (problems, photon streams,
shading points, query blocks) over a one-axis device mesh (``jax.sharding.Mesh`` with the
axis :data:`AXIS`): :func:`split_batch` is ``jax.shard_map`` with the
batch-axis arrays in ``PartitionSpec(AXIS)`` and everything else replicated
(Monte Carlo lane sets, renderer); :func:`run_per_device` lays the batch out
with ``NamedSharding`` and runs the one-device program on every device's
shard (fits: optimistix cannot be traced under ``shard_map``). Either way
each device works on its block alone, with no communication, so the results
are those of one device (papers/devices.md states what is bitwise and what
is statistical).

- :func:`resolve_devices` ``devices`` → a tuple of devices (``None``: the
  run's default, :func:`set_default_devices`, else every local device of the
  default backend; an int n: the first n). Another backend's device, an
  empty list, a repeat → :class:`~birefjax.errors.InputError`.
- :func:`note_devices` / :func:`devices_used`: how many devices each stage
  used (written to ``run.json`` by ``birefjax run``).
- Several hosts: :func:`distributed_settings` reads ``[run]`` of a config
  and the environment (``BIREFJAX_COORDINATOR``, ``BIREFJAX_NUM_PROCESSES``,
  ``BIREFJAX_PROCESS_ID``); :func:`initialize_distributed` calls
  ``jax.distributed.initialize`` with them before the backend starts. After
  it, the default mesh spans the devices of every process
  (``jax.devices()``).
"""

import os

from .errors import InputError

AXIS = "batch"  # the mesh axis every batched entry point splits
ENV_COORDINATOR = "BIREFJAX_COORDINATOR"  # host:port of process 0
ENV_NUM_PROCESSES = "BIREFJAX_NUM_PROCESSES"
ENV_PROCESS_ID = "BIREFJAX_PROCESS_ID"

_DEFAULT_COUNT = [0]  # 0: all devices; set by the CLI from [run] devices
_USED: dict = {}


def set_default_devices(n: int = 0):
    """The device count ``devices=None`` resolves to (0: all)."""
    _DEFAULT_COUNT[0] = int(n)


def _all_devices():
    import jax

    # one process: its local devices; after jax.distributed.initialize: all
    return tuple(jax.devices() if jax.process_count() > 1 else jax.local_devices())


def resolve_devices(devices=None, *, key: str = "devices") -> tuple:
    """``devices`` → a non-empty tuple of distinct devices of the default backend.

    ``None``: the default (see :func:`set_default_devices`; all local devices
    of the default backend, or of every process after
    :func:`initialize_distributed`); an ``int`` n ≥ 1: the first n of those;
    else a sequence of ``jax.Device``. Raises :class:`InputError` (naming
    ``key``) for an empty list, a count above the devices present, a repeat,
    a non-device or a device of another backend.
    """
    import jax

    avail = _all_devices()
    if devices is None:
        devices = _DEFAULT_COUNT[0] or len(avail)
    if isinstance(devices, int) and not isinstance(devices, bool):
        if not 1 <= devices <= len(avail):
            raise InputError(f"asks for {devices} devices; {len(avail)} {jax.default_backend()} devices are present "
                             "(XLA_FLAGS=--xla_force_host_platform_device_count=N gives N CPU devices)", key=key)
        return avail[:devices]
    devs = tuple(devices)
    if not devs:
        raise InputError("empty device list: give None (all local devices), a count, or at least one jax.Device", key=key)
    backend = jax.default_backend()
    for d in devs:
        platform = getattr(d, "platform", None)
        if platform is None or not hasattr(d, "id"):
            raise InputError(f"{d!r} is not a jax.Device", key=key)
        if platform != backend:
            raise InputError(f"{d} is a {platform} device but the default backend is {backend}: pass devices "
                             f"of {backend} (jax.devices()), or switch the backend (JAX_PLATFORMS={platform})", key=key)
    if len(set(devs)) != len(devs):
        raise InputError(f"device list names a device twice: {[str(d) for d in devs]}", key=key)
    return devs


def batch_mesh(devices):
    """A one-axis :class:`jax.sharding.Mesh` (axis :data:`AXIS`) over ``devices``."""
    import numpy as np
    from jax.sharding import Mesh

    return Mesh(np.array(list(devices), dtype=object), (AXIS,))


def split_batch(fn, devices, in_batched, out_batched=True):
    """``fn`` run per device on its block of the batch axis (``jax.shard_map``).

    ``in_batched``: per positional argument of ``fn``, True (leading axis
    split over the devices: its length must be a multiple of their count)
    or False (replicated: every device gets all of it); a pytree argument
    gets one flag for all its leaves. ``out_batched``: the same for the
    outputs (True: concatenated along the leading axis). Each device runs
    ``fn`` on its block alone (no collective), so a row's result is the
    one-device result wherever the arithmetic per row does not depend on the
    block's length.
    """
    import jax
    from jax.sharding import PartitionSpec as P

    spec = lambda b: P(AXIS) if b else P()
    out = jax.tree_util.tree_map(spec, out_batched) if not isinstance(out_batched, bool) else spec(out_batched)
    return jax.shard_map(fn, mesh=batch_mesh(devices), in_specs=tuple(spec(b) for b in in_batched),
                         out_specs=out, check_vma=False)


def run_per_device(fn, devices, args, in_batched):
    """Run the one-device program ``fn`` (jitted) on every device's block, no
    collective: the batch-axis arguments (``in_batched`` True; length a
    multiple of the device count) are laid out with
    ``NamedSharding(batch_mesh(devices), P(AXIS))``, each device's shard is
    handed to ``fn`` (committed there, so the call runs there; the calls are
    dispatched asynchronously and run concurrently), the replicated
    arguments are copied to every device, and the outputs are assembled
    into global arrays with the same sharding
    (``jax.make_array_from_single_device_arrays``). Each device runs
    exactly the one-device program on whole rows of the batch, so a row's
    numbers are the one-device numbers.

    For bodies ``jax.shard_map`` cannot trace: optimistix/lineax solves
    compare pytree structures by ``jax.eval_shape``, which inside a
    ``shard_map`` body carries the manual mesh's sharding on one side only
    ("pytree does not match out_structure", jax 0.10.2, lineax 0.1.1); and
    the partitioner route (``vmap`` over a device axis under ``NamedSharding``)
    puts a cross-device reduction in every ``while_loop`` step (measured 2.6×
    slower than one device for the fits)."""
    _, per_device = device_blocks(devices, args, in_batched)
    return assemble_blocks(devices, [fn(*a) for a in per_device])


def device_blocks(devices, args, in_batched):
    """(this process's devices, per device its argument list): the batch-axis
    arguments (``in_batched`` True) cut into the blocks of
    ``NamedSharding(batch_mesh(devices), P(AXIS))``, each committed to its
    device, the others copied to every device (:func:`run_per_device`)."""
    import jax
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    split = NamedSharding(batch_mesh(devices), P(AXIS))
    # with several processes each one runs only its own (addressable) devices
    local = [d for d in devices if d.process_index == jax.process_index()]
    per_device = [[] for _ in local]
    for arg, batched in zip(args, in_batched, strict=True):
        if batched:
            leaves, treedef = jax.tree_util.tree_flatten(arg)
            shards = [{s.device: s.data for s in jax.device_put(x, split).addressable_shards} for x in leaves]
            for i, d in enumerate(local):
                per_device[i].append(jax.tree_util.tree_unflatten(treedef, [sh[d] for sh in shards]))
        else:
            for i, d in enumerate(local):
                per_device[i].append(jax.device_put(arg, d))
    return local, per_device


def assemble_blocks(devices, outs):
    """Per-device output pytrees (equal blocks, in the order of
    :func:`device_blocks`' devices) → global arrays split over ``devices``."""
    import jax
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    split = NamedSharding(batch_mesh(devices), P(AXIS))

    def assemble(*blocks):  # equal blocks: the batch was split evenly
        shape = (blocks[0].shape[0] * len(devices),) + blocks[0].shape[1:]
        return jax.make_array_from_single_device_arrays(shape, split, list(blocks))

    return jax.tree_util.tree_map(assemble, *outs)


def padded_length(n: int, multiple: int) -> int:
    """Smallest multiple of ``multiple`` that is ≥ max(n, 1)."""
    return -(-max(int(n), 1) // multiple) * multiple


def to_host(x):
    """A (possibly sharded) jax array → numpy; with several processes the
    shards of the others are gathered first
    (``jax.experimental.multihost_utils.process_allgather``)."""
    import jax
    import numpy as np

    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def note_devices(stage: str, n: int):
    """Record that ``stage`` ran on ``n`` devices (the largest count seen)."""
    _USED[stage] = max(int(n), _USED.get(stage, 0))


def devices_used(reset: bool = False) -> dict:
    """``{stage: devices}`` noted since the last reset."""
    out = dict(_USED)
    if reset:
        _USED.clear()
    return out


def distributed_settings(run=None, environ=None) -> dict | None:
    """Arguments of ``jax.distributed.initialize`` for this process, or None.

    From the config's ``[run]`` section (``distributed``, ``coordinator``,
    ``num_processes``, ``process_id``; unset: ``""``/``0``/``-1``) and the
    environment (``BIREFJAX_COORDINATOR`` = ``host:port`` of process 0,
    ``BIREFJAX_NUM_PROCESSES``, ``BIREFJAX_PROCESS_ID``); a config value wins
    over the environment. Multi-host runs are on when ``run.distributed`` is
    true or ``BIREFJAX_COORDINATOR`` is set. With none of the three given,
    ``{}``: ``jax.distributed.initialize()`` finds them itself on a cluster
    it knows (SLURM, Open MPI, Cloud TPU). Raises :class:`InputError` for a
    partial or malformed set.
    """
    env = os.environ if environ is None else environ
    on = bool(getattr(run, "distributed", False)) or bool(env.get(ENV_COORDINATOR))
    if not on:
        return None
    coord = getattr(run, "coordinator", "") or env.get(ENV_COORDINATOR, "")

    def integer(attr, name, unset):
        v = getattr(run, attr, unset)
        if v != unset:
            return int(v)
        text = env.get(name, "")
        if not text:
            return None
        try:
            return int(text)
        except ValueError:
            raise InputError(f"must be an integer, got {text!r}", key=name) from None

    n = integer("num_processes", ENV_NUM_PROCESSES, 0)
    pid = integer("process_id", ENV_PROCESS_ID, -1)
    given = {"coordinator_address": coord or None, "num_processes": n, "process_id": pid}
    if not any(v is not None for v in given.values()):
        return {}
    if any(v is None for v in given.values()):
        missing = [k for k, v in given.items() if v is None]
        raise InputError(f"multi-host run needs coordinator, num_processes and process_id together (missing {missing}; "
                         f"config [run] or {ENV_COORDINATOR}/{ENV_NUM_PROCESSES}/{ENV_PROCESS_ID})", key="run")
    if ":" not in coord:
        raise InputError(f"coordinator must be host:port, got {coord!r}", key="run.coordinator")
    if not (n >= 1 and 0 <= pid < n):
        raise InputError(f"need num_processes >= 1 and 0 <= process_id < num_processes, got {n} and {pid}", key="run")
    return given


def process_index() -> int:
    """This process's index among the processes of a multi-host run (0 alone)."""
    import jax

    return int(jax.process_index())


def is_lead_process() -> bool:
    """Whether this process writes the outputs: process 0 (every process
    computes the same global arrays; the others discard their copies)."""
    return process_index() == 0


def initialize_distributed(settings: dict | None) -> bool:
    """``jax.distributed.initialize(**settings)`` (must run before JAX starts
    its backend); None: single host, nothing done. Returns whether it ran."""
    if settings is None:
        return False
    import jax

    jax.distributed.initialize(**settings)
    return True
