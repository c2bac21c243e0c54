"""Loading, validating and resolving configuration.

:func:`load_config` is the one function that owns the precedence of settings::

    command-line option  >  environment variable  >  config file  >  built-in default

Environment variables are named ``EXOHIL_<SECTION>__<KEY>`` (two underscores between
levels, e.g. ``EXOHIL_TIMING__DURATION_S=5`` or ``EXOHIL_CONTROLLER__MFACC__RHO=0.5``);
their values are read as TOML values (``5``, ``[1, 2]``, ``"piqp"``), or as a plain
string when they are not valid TOML. Command-line overrides are dotted keys
(``{"timing.duration_s": 5.0}``).
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
import operator
import os
import sys
import types
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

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

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ENV_PREFIX = "EXOHIL_"
_MAX_NODE_ID = 8


def shipped_configs() -> list[str]:
    """Names of the configurations shipped with exo-hil."""
    root = importlib.resources.files("configs")
    return sorted(p.name[: -len(".toml")] for p in root.iterdir() if p.name.endswith(".toml"))


def read_config_source(source: str | os.PathLike[str]) -> tuple[str, str]:
    """Return ``(label, text)`` of a shipped config name or a file path."""
    text_source = os.fspath(source)
    looks_like_name = (
        os.sep not in text_source and "/" not in text_source and not text_source.endswith(".toml")
    )
    if looks_like_name:
        resource = importlib.resources.files("configs") / f"{text_source}.toml"
        if resource.is_file():
            return f"<shipped config {text_source}>", resource.read_text(encoding="utf-8")
        raise ConfigFileError(
            f"unknown config {text_source!r}: expected a shipped name "
            f"({', '.join(shipped_configs())}) or a path to a .toml file"
        )
    path = Path(text_source)
    try:
        return str(path), path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigFileError(f"{path}: config file not found") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigFileError(f"{path}: cannot read config file: {err}") from err


def parse_toml(label: str, text: str) -> dict[str, Any]:
    """Parse TOML text, turning syntax errors into :class:`ConfigSyntaxError`."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigSyntaxError(f"{label}: invalid TOML: {err}") from err


def env_overrides(environ: Mapping[str, str]) -> dict[str, Any]:
    """Dotted-key overrides from ``EXOHIL_<SECTION>__<KEY>`` environment variables."""
    out: dict[str, Any] = {}
    section_names = {f.name for f in dataclasses.fields(Config)}
    for name, raw in environ.items():
        if not name.startswith(ENV_PREFIX) or "__" not in name[len(ENV_PREFIX) :]:
            continue
        parts = name[len(ENV_PREFIX) :].lower().split("__")
        if parts[0] not in section_names:
            continue  # EXOHIL_VBUS_DIR and friends are not config keys
        try:
            value: Any = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        out[".".join(parts)] = value
    return out


def merge_overrides(
    data: dict[str, Any], overrides: Mapping[str, Any], label: str
) -> dict[str, Any]:
    """Return a copy of nested ``data`` with dotted-key ``overrides`` applied."""
    merged: dict[str, Any] = _deep_copy(data)
    for dotted, value in overrides.items():
        node = merged
        keys = dotted.split(".")
        for key in keys[:-1]:
            child = node.setdefault(key, {})
            if not isinstance(child, dict):
                raise ConfigTypeError(f"{label}: {dotted}: expected a table at {key!r}")
            node = child
        node[keys[-1]] = value
    return merged


def _deep_copy(data: dict[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, dict) else v for k, v in data.items()}


def load_config(
    source: str | os.PathLike[str] | None = None,
    *,
    overrides: Mapping[str, Any] | None = None,
    environ: Mapping[str, str] | None = None,
) -> Config:
    """Load, resolve and validate a configuration.

    Parameters
    ----------
    source
        A shipped config name (``"example3"``), a path to a TOML file, or None for the
        built-in defaults (which are the paper's Example 3).
    overrides
        Command-line overrides as dotted keys; they win over everything.
    environ
        Environment to read ``EXOHIL_…`` variables from (default: ``os.environ``).
    """
    if source is None:
        label, data = "<defaults>", {}
    else:
        label, text = read_config_source(source)
        data = parse_toml(label, text)
        if "name" not in data and not label.startswith("<"):
            data["name"] = Path(label).stem
    env = os.environ if environ is None else environ
    data = merge_overrides(data, env_overrides(env), label)
    data = merge_overrides(data, overrides or {}, label)
    return build_config(data, label)


def build_config(data: Mapping[str, Any], label: str = "<config>") -> Config:
    """Build a validated :class:`Config` from a nested mapping (a parsed TOML file)."""
    robot = data.get("robot", {})
    if isinstance(robot, Mapping) and "joints" in robot and "node_ids" not in robot:
        raise MissingValueError(
            f"{label}: [robot] node_ids: required when [robot] joints is given "
            "(one CAN node id per joint)"
        )
    n = _joint_count(data, label)
    config = _build(Config, data, label, "", n)
    assert isinstance(config, Config)
    _check_cross_fields(config, label)
    return config


def _joint_count(data: Mapping[str, Any], label: str) -> int:
    robot = data.get("robot", {})
    joints = robot.get("joints") if isinstance(robot, Mapping) else None
    if joints is None:
        return len(Config().robot.joints)
    if not isinstance(joints, list) or not joints or not all(isinstance(j, str) for j in joints):
        raise ConfigTypeError(
            f"{label}: [robot] joints: expected a non-empty list of joint names, found {joints!r}"
        )
    if len(joints) > _MAX_NODE_ID:
        raise ConfigRangeError(
            f"{label}: [robot] joints: expected at most {_MAX_NODE_ID} joints, found {len(joints)}"
        )
    return len(joints)


def _where(section: str, key: str) -> str:
    return f"[{section}] {key}" if section else key


def _build(cls: type[Any], data: Any, label: str, section: str, n: int) -> Any:
    if not isinstance(data, Mapping):
        raise ConfigTypeError(
            f"{label}: [{section}]: expected a table, found {type(data).__name__} {data!r}"
        )
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = f"[{section}] " if section else ""
        valid = ", ".join(sorted(fields))
        raise UnknownKeyError(f"{label}: {where}{unknown[0]}: unknown key; expected one of {valid}")
    kwargs: dict[str, Any] = {}
    for name, fld in fields.items():
        hint = hints[name]
        sub = f"{section}.{name}" if section else name
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            kwargs[name] = _build(hint, data.get(name, {}), label, sub, n)
            continue
        meta = fld.metadata
        if name in data:
            value = _coerce(hint, data[name], label, section, name)
        else:
            value = _default(fld)
            if meta.get("per_joint"):
                value = _default_per_joint(value, n, label, section, name)
        if meta.get("per_joint"):
            value = _broadcast(value, n, label, section, name)
        _check_range(meta, value, label, section, name)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as err:
        if isinstance(err, ConfigError):
            raise
        raise ConfigRangeError(f"{label}: [{section}]: {err}") from err


def _default(fld: dataclasses.Field[Any]) -> Any:
    if fld.default is not dataclasses.MISSING:
        return fld.default
    if fld.default_factory is not dataclasses.MISSING:
        return fld.default_factory()
    raise AssertionError(f"schema field {fld.name} has no default")  # pragma: no cover


def _default_per_joint(value: tuple[float, ...], n: int, label: str, section: str, key: str) -> Any:
    if len(value) == 1 or len(value) == n:
        return value
    if len(value) > n:
        return value[:n]  # defaults are listed for the 5 joints of the default robot
    raise MissingValueError(
        f"{label}: {_where(section, key)}: required for a robot of {n} joints "
        f"(the built-in default covers only {len(value)})"
    )


def _broadcast(value: tuple[float, ...], n: int, label: str, section: str, key: str) -> Any:
    if len(value) == 1:
        return value * n
    if len(value) != n:
        raise ConfigRangeError(
            f"{label}: {_where(section, key)}: expected one value per joint ({n}), "
            f"found {len(value)}"
        )
    return value


def _type_name(hint: Any) -> str:
    origin = typing.get_origin(hint)
    if origin is tuple:
        (item, _ellipsis) = typing.get_args(hint)
        return f"a {_type_name(item)} or a list of them"
    names = {float: "number", int: "integer", str: "string", bool: "boolean"}
    return names.get(hint, str(hint))


def _coerce(hint: Any, value: Any, label: str, section: str, key: str) -> Any:
    """Check ``value`` against the annotation ``hint``; return it in the field's type."""
    origin = typing.get_origin(hint)
    if origin is tuple:
        (item, _ellipsis) = typing.get_args(hint)
        items = value if isinstance(value, list) else [value]
        return tuple(_coerce_scalar(item, v, label, section, key, hint) for v in items)
    if origin in (typing.Union, types.UnionType):  # pragma: no cover - not used yet
        raise ConfigTypeError(f"{label}: {_where(section, key)}: unsupported type {hint}")
    return _coerce_scalar(hint, value, label, section, key, hint)


def _coerce_scalar(item: Any, value: Any, label: str, section: str, key: str, hint: Any) -> Any:
    ok: bool
    if item is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        if ok and not math.isfinite(value):
            raise ConfigRangeError(
                f"{label}: {_where(section, key)}: expected a finite number, found {value!r}"
            )
        value = float(value) if ok else value
    elif item is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif item is bool:
        ok = isinstance(value, bool)
    elif item is str:
        ok = isinstance(value, str)
    else:  # pragma: no cover - schema error
        raise AssertionError(f"unsupported schema type {item!r}")
    if not ok:
        raise ConfigTypeError(
            f"{label}: {_where(section, key)}: expected {_type_name(hint)}, "
            f"found {type(value).__name__} {value!r}"
        )
    return value


_COMPARE: dict[str, Callable[[float, float], bool]] = {
    ">=": operator.ge,
    ">": operator.gt,
    "<=": operator.le,
    "<": operator.lt,
}


def _check_range(meta: Mapping[str, Any], value: Any, label: str, section: str, key: str) -> None:
    values = value if isinstance(value, tuple) else (value,)
    choices = meta.get("choices")
    for v in values:
        if choices is not None and v not in choices:
            raise ConfigRangeError(
                f"{label}: {_where(section, key)}: expected one of "
                f"{', '.join(map(str, choices))}, found {v!r}"
            )
        if isinstance(v, bool) or not isinstance(v, int | float):
            continue
        for op, bound in (
            (">=", meta.get("ge")),
            (">", meta.get("gt")),
            ("<=", meta.get("le")),
            ("<", meta.get("lt")),
        ):
            if bound is not None and not _COMPARE[op](v, bound):
                raise ConfigRangeError(
                    f"{label}: {_where(section, key)}: expected a value {op} {bound}, found {v!r}"
                )


def _check_cross_fields(cfg: Config, label: str) -> None:
    robot = cfg.robot
    if len(robot.node_ids) != robot.n:
        raise ConfigRangeError(
            f"{label}: [robot] node_ids: expected one node id per joint ({robot.n}), "
            f"found {len(robot.node_ids)}"
        )
    if len(set(robot.node_ids)) != len(robot.node_ids) or not all(
        1 <= i <= _MAX_NODE_ID for i in robot.node_ids
    ):
        raise ConfigRangeError(
            f"{label}: [robot] node_ids: expected distinct ids in 1..{_MAX_NODE_ID}, "
            f"found {list(robot.node_ids)}"
        )
    pairs = (
        (
            "limits",
            "torque_min_nm",
            cfg.limits.torque_min_nm,
            "torque_max_nm",
            cfg.limits.torque_max_nm,
        ),
        (
            "envelope",
            "position_min_rad",
            cfg.envelope.position_min_rad,
            "position_max_rad",
            cfg.envelope.position_max_rad,
        ),
        (
            "drives",
            "position_min_rad",
            cfg.drives.position_min_rad,
            "position_max_rad",
            cfg.drives.position_max_rad,
        ),
    )
    for section, lo_key, lo, hi_key, hi in pairs:
        for i, (a, b) in enumerate(zip(lo, hi, strict=True)):
            if not a < b:
                raise ConfigRangeError(
                    f"{label}: [{section}] {lo_key}: expected {lo_key} < {hi_key} "
                    f"for joint {i + 1}, found {a!r} >= {b!r}"
                )
    if cfg.patient.payload_joint > robot.n:
        raise ConfigRangeError(
            f"{label}: [patient] payload_joint: expected a joint in 1..{robot.n}, "
            f"found {cfg.patient.payload_joint}"
        )
    if cfg.session.seed < 0:  # pragma: no cover - guarded by the field range
        raise ConfigRangeError(f"{label}: [session] seed: expected >= 0")


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """A plain nested dict of a config (tuples as lists), for printing and logging."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = config_to_dict(value)
        elif isinstance(value, tuple):
            out[f.name] = list(value)
        else:
            out[f.name] = value
    return out
