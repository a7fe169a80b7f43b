"""Configuration as typed dataclasses loaded from TOML; the paper's values are the defaults.

One loader for every process: ``load_config(path, ConfigClass, section)``. A missing file, a TOML
syntax error, an unknown key or a value of the wrong type raises :class:`ConfigError` whose message
names the file and the key, so a process fails at start with a message a user can act on.
Nested dataclasses map to TOML tables.
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import sys
import typing
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


class ConfigError(ValueError):
    """A configuration file or option that cannot be used; the message names it."""


def _coerce(value, annotation, where: str):
    origin = typing.get_origin(annotation)
    if dataclasses.is_dataclass(annotation):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {type(value).__name__}")
        return from_dict(annotation, value, where)
    if origin is typing.Union:
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if value is None:
            return None
        for a in args:
            try:
                return _coerce(value, a, where)
            except ConfigError:
                continue
        raise ConfigError(f"{where}: {value!r} does not fit {annotation}")
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__}")
        args = typing.get_args(annotation)
        inner = args[0] if args else typing.Any
        return tuple(_coerce(v, inner, where) for v in value) if origin is tuple else [
            _coerce(v, inner, where) for v in value]
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def from_dict(cls, data: dict, where: str = ""):
    """Build dataclass ``cls`` from ``data``; unknown keys and wrong types raise ConfigError."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where or cls.__name__}: unknown key(s) {', '.join(unknown)}; "
                          f"known: {', '.join(sorted(fields))}")
    kwargs = {k: _coerce(v, hints[k], f"{where}.{k}" if where else k) for k, v in data.items()}
    try:
        obj = cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where or cls.__name__}: {exc}") from exc
    return obj


def read_toml(path) -> dict:
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file {p}: not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {p}: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"config file {p}: {exc}") from None


def load_config(path, cls, section: str | None = None):
    """``cls`` with defaults overridden by table ``section`` of TOML file ``path`` (None: defaults)."""
    if path is None:
        return cls()
    data = read_toml(path)
    if section is not None:
        data = data.get(section, {})
    return from_dict(cls, data, f"{path}:[{section}]" if section else str(path))


def with_overrides(obj, where: str = "option", **overrides):
    """A copy of dataclass ``obj`` with non-None ``overrides`` (command-line options) applied."""
    changes = {k: v for k, v in overrides.items() if v is not None}
    try:
        return dataclasses.replace(obj, **changes)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def default_run_dir(base: str | os.PathLike = "runs") -> Path:
    """``runs/<UTC timestamp>/`` (a suffix is added if it exists already)."""
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%d-%H%M%S")
    path = Path(base) / stamp
    n = 1
    while path.exists():
        path = Path(base) / f"{stamp}-{n}"
        n += 1
    return path
