"""The contract between ``birefjax run`` and an experiment module.

An experiment is a file ``experiments/<name>.py`` that the CLI imports by
path. What it must and may provide is declared here, once:

- required (:class:`Experiment`, a :class:`typing.Protocol`):

  - ``Config``: the config schema, a dataclass subclassing
    :class:`birefjax.config.ExperimentConfig`;
  - ``run(cfg, ctx) -> dict``: compute and write outputs through ``ctx``
    (a :class:`birefjax.runs.RunContext`); the dict goes into run.json's
    ``results``;

- optional (:data:`OPTIONAL`, with their defaults):

  - ``SMOKE``: ``{"dotted.key": value}`` overrides of the CI-sized variant
    (``--smoke``); default ``{}``;
  - ``HOST_DEVICES``: ``True`` to give the process one XLA CPU device per
    core (independent streams, e.g. the Monte Carlo walk); default False;
  - ``check_inputs(cfg, config_path)``: validate data-file contents before
    any output folder exists (raise :class:`~birefjax.errors.InputError`);
  - ``estimate_memory(cfg) -> (bytes, key) | None``: the run's peak memory
    and the config key that drives it.

:func:`checked_experiment` checks a module against this contract once, at
load (a missing or mistyped member is one :class:`InputError` naming the
file), and returns an :class:`ExperimentSpec` whose fields the CLI reads;
nothing downstream probes the module.

Standard library only (plus :mod:`birefjax.config` and
:mod:`birefjax.errors`).
"""

import dataclasses
import types
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from .config import ExperimentConfig
from .errors import InputError

__all__ = ["OPTIONAL", "Experiment", "ExperimentSpec", "checked_experiment"]


@runtime_checkable
class Experiment(Protocol):
    """The members every experiment module has (module docstring)."""

    Config: type

    def run(self, cfg, ctx) -> dict: ...


# name → (what it must be, default). The callables are the hooks, called
# before JAX starts; SMOKE's keys are dotted config keys.
OPTIONAL: dict[str, tuple[str, Any]] = {
    "SMOKE": ("a dict of dotted config keys to values", None),
    "HOST_DEVICES": ("a bool", False),
    "check_inputs": ("a function (cfg, config_path)", None),
    "estimate_memory": ("a function (cfg) -> (bytes, key) or None", None),
}


@dataclasses.dataclass(frozen=True)
class ExperimentSpec:
    """A checked experiment: its members as typed fields (defaults filled in)."""

    name: str
    path: Path
    Config: type
    run: Callable
    doc: str = ""
    module: types.ModuleType | None = None  # the loaded file (its own helpers, e.g. for tests)
    SMOKE: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    HOST_DEVICES: bool = False
    check_inputs: Callable | None = None
    estimate_memory: Callable | None = None


def _optional_ok(name: str, value) -> bool:
    if name == "SMOKE":
        return isinstance(value, Mapping) and all(isinstance(k, str) and k for k in value)
    if name == "HOST_DEVICES":
        return isinstance(value, bool)
    return callable(value)


def checked_experiment(module: types.ModuleType, name: str, path) -> ExperimentSpec:
    """Check ``module`` against the contract (module docstring) and return its
    :class:`ExperimentSpec`. Raises :class:`InputError` naming ``path`` for a
    missing required member, a ``Config`` that is not an
    :class:`~birefjax.config.ExperimentConfig` dataclass, a ``run`` that is
    not callable, or an optional member of the wrong kind."""
    path = Path(path)
    members = vars(module)
    for attr in ("Config", "run"):
        if attr not in members:
            raise InputError(f"experiment module has no {attr!r}", path=path)
    if not isinstance(module, Experiment):  # the Protocol's own check (both present)
        raise InputError("experiment module does not provide Config and run", path=path)
    cfg_cls = members["Config"]
    if not (isinstance(cfg_cls, type) and issubclass(cfg_cls, ExperimentConfig) and dataclasses.is_dataclass(cfg_cls)):
        raise InputError("experiment module's Config must be a dataclass subclassing birefjax.config.ExperimentConfig",
                         path=path)
    if not callable(members["run"]):
        raise InputError("experiment module's run must be a function run(cfg, ctx)", path=path)
    optional = {}
    for attr, (what, default) in OPTIONAL.items():
        value = members.get(attr, default)
        if value is not None and value is not default and not _optional_ok(attr, value):
            raise InputError(f"experiment module's {attr} must be {what}, got {type(value).__name__}", path=path)
        if value is not None:
            optional[attr] = dict(value) if attr == "SMOKE" else value
    return ExperimentSpec(name=name, path=path, Config=cfg_cls, run=members["run"],
                          doc=(module.__doc__ or "").strip(), module=module, **optional)
