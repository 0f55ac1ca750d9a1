"""Configurations from Python: overrides as `--set` does them, the command line's errors."""

import pytest

import foraging_swarm as fs
from conftest import config_path


def test_a_broken_override_raises_a_config_error_naming_the_file_and_the_key():
    with pytest.raises(fs.ConfigError) as e:
        fs.Config.load(config_path("symmetric"), {"radio.range": -1.0})
    assert e.value.key == "radio.range"
    assert e.value.file.endswith("configs/symmetric.toml")
    assert str(e.value) == f"{e.value.file}: `radio.range`: {e.value.rule}"
    assert isinstance(e.value, ValueError)


def test_an_unknown_key_is_refused_with_its_name():
    with pytest.raises(fs.ConfigError) as e:
        fs.Config.load(config_path("symmetric"), ["controller.epsilonn=0.1"])
    assert "epsilonn" in str(e.value)


def test_a_dict_config_is_validated_like_a_file_and_named_in_its_errors():
    base = fs.Config.load(config_path("symmetric")).to_dict()
    base["swarm"]["agents"] = 0
    with pytest.raises(fs.ConfigError) as e:
        fs.Config.load(base, name="notebook")
    assert (e.value.file, e.value.key) == ("notebook", "swarm.agents")
    # a dict round-trips (an absent optional key comes back as None, its default)
    base["swarm"]["agents"] = 12
    assert base["radio"]["n_buf"] is None
    assert fs.Config.load(base).to_dict() == base
    base["metrics"]["dmin"] = [[2, None]]
    with pytest.raises(fs.ConfigError) as e:
        fs.Config.load(base, name="notebook")
    assert e.value.key == "metrics.dmin"


def test_overrides_and_shorthands_apply_as_on_the_command_line():
    cfg = fs.Config.load(config_path("symmetric"), {"radio.range": 0.5, "controller.epsilon": 0.1},
                         agents=40, duration=100, seed=7, controller="extended")
    assert cfg["radio.range"] == 0.5 and cfg["controller.epsilon"] == 0.1
    assert (cfg.agents, cfg.seed, cfg["run.duration"]) == (40, 7, 100.0)
    # --duration keeps the default window, the second half
    assert cfg["run.metric_window"] == [50.0, 100.0]
    # the extended controller's keys, and a --set of one of them still wins
    assert cfg["controller.random_turn"] == "normal" and cfg["controller.stall_steps"] == 10
    cfg2 = cfg.set({"controller.stall_steps": 3}, controller="extended")
    assert cfg2["controller.stall_steps"] == 3 and cfg2.agents == 40
    with pytest.raises(fs.ConfigError) as e:
        cfg.set(controller="fancy")
    assert e.value.key == "controller.preset"
