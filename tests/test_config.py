"""Configuration loading: shipped configs, precedence, and malformed input."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from exo_hil.config import build_config, load_config, shipped_configs
from exo_hil.config.schema import Config
from exo_hil.errors import (
    ConfigError,
    ConfigFileError,
    ConfigRangeError,
    ConfigSyntaxError,
    ConfigTypeError,
    MissingValueError,
    UnknownKeyError,
)


def test_defaults_are_the_papers_example3() -> None:
    cfg = load_config(None, environ={})
    assert cfg.robot.n == 5
    assert cfg.controller.name == "mfacc"
    assert cfg.controller.mfacc.gamma == (255.0, 105.0, 51.0, 3.0, 6.0)
    assert cfg.limits.torque_max_nm == (10.0,) * 5
    assert cfg.timing.period_s == 0.001


@pytest.mark.parametrize("name", shipped_configs())
def test_every_shipped_config_loads(name: str) -> None:
    cfg = load_config(name, environ={})
    assert cfg.name == name
    assert len(cfg.robot.node_ids) == cfg.robot.n


def test_example3_file_equals_builtin_defaults_where_it_speaks() -> None:
    assert load_config("example3", environ={}).controller == Config().controller


def test_precedence_cli_over_env_over_file_over_default(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[timing]\nduration_s = 3.0\n[controller]\nname = 'mfac'\n")
    env = {"EXOHIL_TIMING__DURATION_S": "4.5", "EXOHIL_SESSION__SEED": "9"}
    assert load_config(path, environ={}).timing.duration_s == 3.0
    cfg = load_config(path, environ=env)
    assert cfg.timing.duration_s == 4.5
    assert cfg.session.seed == 9
    assert cfg.controller.name == "mfac"
    cfg = load_config(path, environ=env, overrides={"timing.duration_s": 1.0})
    assert cfg.timing.duration_s == 1.0
    assert load_config(None, environ={}).timing.duration_s == 20.0


def test_env_string_values_and_unrelated_variables_are_ignored() -> None:
    env = {"EXOHIL_CONTROLLER__QP": "piqp", "EXOHIL_VBUS_DIR": "/tmp/x", "EXOHILX": "1"}
    assert load_config(None, environ=env).controller.qp == "piqp"


def test_scalar_broadcasts_and_3dof_takes_first_defaults(tmp_path: Path) -> None:
    path = tmp_path / "three.toml"
    path.write_text(
        "[robot]\njoints = ['a', 'b', 'c']\nnode_ids = [1, 2, 3]\n[limits]\ntorque_max_nm = 7\n"
    )
    cfg = load_config(path, environ={})
    assert cfg.limits.torque_max_nm == (7.0, 7.0, 7.0)
    assert cfg.controller.mfacc.gamma == (255.0, 105.0, 51.0)
    assert cfg.name == "three"


def test_config_is_frozen() -> None:
    cfg = load_config(None, environ={})
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.timing.period_s = 1.0  # type: ignore[misc]


MALFORMED: list[tuple[str, str, type[ConfigError], str]] = [
    ("unknown top-level key", "colour = 'red'\n", UnknownKeyError, "colour"),
    ("unknown section key", "[timing]\nperiod = 0.001\n", UnknownKeyError, "period"),
    ("unknown nested key", "[controller.mfacc]\nrh0 = 1.0\n", UnknownKeyError, "rh0"),
    ("string for number", "[timing]\nperiod_s = 'fast'\n", ConfigTypeError, "period_s"),
    ("bool for number", "[limits]\ntorque_max_nm = true\n", ConfigTypeError, "torque_max_nm"),
    ("float for int", "[session]\nseed = 1.5\n", ConfigTypeError, "seed"),
    ("table for scalar", "[timing.period_s]\nx = 1\n", ConfigTypeError, "period_s"),
    ("scalar for section", "timing = 3\n", ConfigTypeError, "timing"),
    (
        "negative torque limit",
        "[limits]\ntorque_max_nm = -1.0\n",
        ConfigRangeError,
        "torque_max_nm",
    ),
    ("period of zero", "[timing]\nperiod_s = 0\n", ConfigRangeError, "period_s"),
    (
        "more gains than joints",
        "[controller.mfacc]\ngamma = [1, 2, 3, 4, 5, 6]\n",
        ConfigRangeError,
        "gamma",
    ),
    ("unknown controller", "[controller]\nname = 'pid'\n", ConfigRangeError, "name"),
    ("rho above 1", "[controller.mfacc]\nrho = 1.5\n", ConfigRangeError, "rho"),
    ("nan value", "[timing]\nduration_s = nan\n", ConfigRangeError, "duration_s"),
    (
        "min above max",
        "[limits]\ntorque_min_nm = -1.0\ntorque_max_nm = 1.0\n[drives]\nposition_min_rad = 3.0\n",
        ConfigRangeError,
        "position_min_rad",
    ),
    (
        "duplicate node ids",
        "[robot]\njoints = ['a', 'b']\nnode_ids = [1, 1]\n",
        ConfigRangeError,
        "node_ids",
    ),
    (
        "node id out of range",
        "[robot]\njoints = ['a']\nnode_ids = [9]\n",
        ConfigRangeError,
        "node_ids",
    ),
    ("joints without node ids", "[robot]\njoints = ['a', 'b']\n", MissingValueError, "node_ids"),
    (
        "six joints, gains for five",
        "[robot]\njoints = ['a','b','c','d','e','f']\nnode_ids = [1,2,3,4,5,6]\n",
        MissingValueError,
        "gamma",
    ),
    (
        "wrong-length node ids",
        "[robot]\njoints = ['a', 'b']\nnode_ids = [1]\n",
        ConfigRangeError,
        "node_ids",
    ),
    (
        "payload on a missing joint",
        "[robot]\njoints = ['a','b','c']\nnode_ids = [1,2,3]\n[patient]\npayload_joint = 5\n",
        ConfigRangeError,
        "payload_joint",
    ),
    ("invalid TOML", "[timing\nperiod_s = 1\n", ConfigSyntaxError, "invalid TOML"),
    ("empty joint list", "[robot]\njoints = []\nnode_ids = []\n", ConfigTypeError, "joints"),
]


@pytest.mark.parametrize(
    ("text", "error", "needle"),
    [case[1:] for case in MALFORMED],
    ids=[case[0] for case in MALFORMED],
)
def test_malformed_config_names_the_key(
    tmp_path: Path, text: str, error: type[ConfigError], needle: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path, environ={})
    assert type(info.value) is error
    message = str(info.value)
    assert needle in message
    assert str(path) in message
    assert "\n" not in message


def test_missing_file_and_unknown_name() -> None:
    with pytest.raises(ConfigFileError, match="not found"):
        load_config("/nonexistent/exo.toml", environ={})
    with pytest.raises(ConfigFileError, match="example3"):
        load_config("no_such_config", environ={})


def test_unreadable_file(tmp_path: Path) -> None:
    path = tmp_path / "binary.toml"
    path.write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(ConfigFileError, match="cannot read"):
        load_config(path, environ={})


def test_errors_are_also_builtin_exceptions() -> None:
    with pytest.raises(ValueError):
        build_config({"timing": {"period_s": 0}})
    with pytest.raises(KeyError):
        build_config({"nope": 1})
    with pytest.raises(TypeError):
        build_config({"timing": {"period_s": "x"}})
