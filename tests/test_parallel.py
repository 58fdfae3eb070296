"""birefjax.parallel in the main process (one device): device resolution,
and the multi-host path as far as one machine allows. ``jax.distributed``
itself needs several processes, so ``initialize`` is monkeypatched and the
test checks that the config keys and the environment (README "Devices and
hosts") reach it as the arguments JAX documents
(``coordinator_address``, ``num_processes``, ``process_id``)."""

import jax
import pytest

from birefjax import parallel
from birefjax.config import RunSection, config_hash
from birefjax.errors import InputError

ENV = {"BIREFJAX_COORDINATOR": "10.0.0.1:1234", "BIREFJAX_NUM_PROCESSES": "4", "BIREFJAX_PROCESS_ID": "2"}


def test_resolve_devices_default_and_errors():
    assert parallel.resolve_devices() == tuple(jax.local_devices())
    assert parallel.resolve_devices(1) == tuple(jax.local_devices()[:1])
    with pytest.raises(InputError, match="empty device list"):
        parallel.resolve_devices([])
    with pytest.raises(InputError, match="not a jax.Device"):
        parallel.resolve_devices(["cpu:0"])


def test_distributed_from_environment_calls_initialize(monkeypatch):
    calls = []
    monkeypatch.setattr(jax.distributed, "initialize", lambda **kw: calls.append(kw))
    s = parallel.distributed_settings(RunSection(), ENV)
    assert parallel.initialize_distributed(s) is True
    assert calls == [{"coordinator_address": "10.0.0.1:1234", "num_processes": 4, "process_id": 2}]


def test_distributed_config_wins_and_off_by_default(monkeypatch):
    assert parallel.distributed_settings(RunSection(), {}) is None
    assert parallel.initialize_distributed(None) is False
    run = RunSection(distributed=True, coordinator="head:9000", num_processes=2, process_id=0)
    assert parallel.distributed_settings(run, ENV) == {"coordinator_address": "head:9000", "num_processes": 2, "process_id": 0}
    # distributed = true alone: jax finds the cluster itself (SLURM, Open MPI, TPU)
    assert parallel.distributed_settings(RunSection(distributed=True), {}) == {}


def test_distributed_bad_settings():
    with pytest.raises(InputError, match="together"):
        parallel.distributed_settings(RunSection(), {"BIREFJAX_COORDINATOR": "h:1"})
    with pytest.raises(InputError, match="host:port"):
        parallel.distributed_settings(RunSection(distributed=True, coordinator="head", num_processes=2, process_id=0), {})
    with pytest.raises(InputError, match="BIREFJAX_PROCESS_ID: must be an integer"):
        parallel.distributed_settings(RunSection(), {**ENV, "BIREFJAX_PROCESS_ID": "x"})
    with pytest.raises(InputError, match="process_id < num_processes"):
        parallel.distributed_settings(RunSection(), {**ENV, "BIREFJAX_PROCESS_ID": "4"})


def test_cli_start_devices_initializes_from_config(monkeypatch, tmp_path):
    """``birefjax run``'s start-up step: [run] of a config file → initialize."""
    from birefjax.cli import start_devices
    from birefjax.config import ExperimentConfig, build, read_toml

    calls = []
    monkeypatch.setattr(jax.distributed, "initialize", lambda **kw: calls.append(kw))
    for k in ENV:
        monkeypatch.delenv(k, raising=False)
    p = tmp_path / "c.toml"
    p.write_text('experiment = "hello"\n[run]\ndistributed = true\ncoordinator = "h0:7000"\nnum_processes = 3\nprocess_id = 1\n')
    cfg = build(ExperimentConfig, read_toml(p), path=p)
    try:
        start_devices(cfg)
    finally:
        parallel.set_default_devices(0)
    assert calls == [{"coordinator_address": "h0:7000", "num_processes": 3, "process_id": 1}]
    # the multi-host keys do not change the config hash; devices does
    assert config_hash(cfg) == config_hash(build(ExperimentConfig, {"experiment": "hello"}))
    assert config_hash(build(ExperimentConfig, {"experiment": "hello", "run": {"devices": 2}})) != config_hash(cfg)


def test_run_with_more_devices_than_present_is_refused(tmp_path, capsys):
    from birefjax.cli import main

    hello = __import__("pathlib").Path(__file__).resolve().parents[1] / "configs" / "hello.toml"
    n = len(jax.local_devices())
    assert main(["run", str(hello), "--set", f"run.devices={n + 1}", "--out", str(tmp_path / "r"), "--quiet"]) == 2
    assert f"run.devices: asks for {n + 1} devices" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
