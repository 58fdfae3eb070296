"""birefjax.experiment: an experiment module is checked once against the
contract (Config, run; optional SMOKE, HOST_DEVICES, check_inputs,
estimate_memory) and read through its ExperimentSpec."""

import dataclasses
import types
from pathlib import Path

import pytest

from birefjax.config import ExperimentConfig
from birefjax.errors import InputError
from birefjax.experiment import OPTIONAL, Experiment, ExperimentSpec, checked_experiment

pytestmark = pytest.mark.single_pass

ROOT = Path(__file__).resolve().parent.parent


@dataclasses.dataclass(frozen=True)
class _Config(ExperimentConfig):
    pass


def _module(**members):
    m = types.ModuleType("x", "A test experiment.\n\nMore.")
    for k, v in {"Config": _Config, "run": lambda cfg, ctx: {}, **members}.items():
        if v is not None:
            setattr(m, k, v)
    return m


def test_defaults_filled_in():
    spec = checked_experiment(_module(), "x", "x.py")
    assert isinstance(spec, ExperimentSpec) and spec.Config is _Config and spec.doc.startswith("A test")
    assert spec.SMOKE == {} and spec.HOST_DEVICES is False and spec.check_inputs is None and spec.estimate_memory is None
    assert set(OPTIONAL) == {"SMOKE", "HOST_DEVICES", "check_inputs", "estimate_memory"}


def test_optional_members_read_once():
    hook = lambda cfg, path: None  # noqa: E731
    spec = checked_experiment(_module(SMOKE={"a.b": 1}, HOST_DEVICES=True, check_inputs=hook), "x", "x.py")
    assert spec.SMOKE == {"a.b": 1} and spec.HOST_DEVICES is True and spec.check_inputs is hook


@pytest.mark.parametrize(
    "members, words",
    [
        ({"run": None}, "no 'run'"),
        ({"Config": None}, "no 'Config'"),
        ({"Config": dict}, "ExperimentConfig"),
        ({"run": 3}, "run must be a function"),
        ({"SMOKE": [("a", 1)]}, "SMOKE must be a dict"),
        ({"HOST_DEVICES": 1}, "HOST_DEVICES must be a bool"),
        ({"estimate_memory": 1024}, "estimate_memory must be a function"),
    ],
)
def test_broken_contract_is_one_input_error_naming_the_file(members, words):
    with pytest.raises(InputError, match=words) as e:
        checked_experiment(_module(**members), "x", "experiments/x.py")
    assert "experiments/x.py" in str(e.value)


def test_every_shipped_experiment_keeps_the_contract():
    """Each experiments/*.py is an Experiment (the Protocol) and passes the load check."""
    from birefjax.cli import load_experiment

    names = sorted(p.stem for p in (ROOT / "experiments").glob("*.py") if not p.name.startswith("_"))
    assert names
    for name in names:
        spec = load_experiment(name)
        assert spec.name == name and callable(spec.run)
        import sys

        assert isinstance(sys.modules[f"birefjax_experiment_{name}"], Experiment)
