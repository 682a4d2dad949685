"""TOML in, Config out (every key type-checked, unknown keys named with a suggestion), `--set` overrides, TOML back out."""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any

from fcbridge.config.model import Config
from fcbridge.text_input import MAX_TOML_BYTES, InputTooLargeError, read_text_bounded
from fcbridge.validation import ConfigError

__all__ = ["apply_overrides", "config_from_dict", "config_to_toml", "load_config"]


def _coerce(tp: Any, value: Any, path: str) -> Any:
    origin = typing.get_origin(tp)
    if origin in (types.UnionType, typing.Union):  # `X | None`: unset is a missing key (TOML has no null)
        (inner,) = [a for a in typing.get_args(tp) if a is not type(None)]
        return _coerce(inner, value, path)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{path} must be finite, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path} must be an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path} must be true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path} must be a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path} must be an array, got {value!r}")
        inner = typing.get_args(tp)[0]
        return tuple(_coerce(inner, v, f"{path}[{i}]") for i, v in enumerate(value))
    raise ConfigError(f"{path}: unsupported type {tp}")  # a bug in the config schema, not in the file


def _suggest(key: str, names: typing.Sequence[str]) -> str:
    close = difflib.get_close_matches(key, names, n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def _section(cls: type, data: Any, path: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"{path} must be a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key in data:
        if key not in names:
            raise ConfigError(f"{path}.{key} is not a known key{_suggest(key, names)} (known: {', '.join(names)})")
    kwargs = {k: _coerce(hints[k], v, f"{path}.{k}") for k, v in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: {exc}") from exc


def config_from_dict(data: dict[str, Any]) -> Config:
    """Build and validate a Config from a parsed TOML document (missing keys take defaults)."""
    if not isinstance(data, dict):
        raise ConfigError("the configuration must be a TOML table")
    hints = typing.get_type_hints(Config)
    names = [f.name for f in dataclasses.fields(Config)]
    for key in data:
        if key not in names:
            raise ConfigError(f"[{key}] is not a known section{_suggest(key, names)} (known: {', '.join(names)})")
    return Config(**{k: _section(hints[k], v, k) for k, v in data.items()})


def _parse_override(item: str) -> tuple[list[str], Any]:
    if "=" not in item:
        raise ConfigError(f"--set expects KEY=VALUE with a dotted key, got {item!r}")
    key, raw = item.split("=", 1)
    parts = key.strip().split(".")
    if len(parts) != 2 or not all(parts):
        raise ConfigError(f"--set key must be section.key, got {key!r}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # a bare word is a string, as users type it on a shell
    except RecursionError:  # tomllib parses nested arrays recursively
        raise ConfigError(f"--set {key.strip()}: the value nests too deeply") from None
    except ValueError as exc:  # not TOML's own error: an integer past Python's digit limit
        raise ConfigError(f"--set {key.strip()}: {exc}") from None
    return parts, value


def apply_overrides(data: dict[str, Any], overrides: typing.Iterable[str]) -> dict[str, Any]:
    """Return a copy of the raw TOML dict with `section.key=value` overrides applied."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for item in overrides:
        (section, key), value = _parse_override(item)
        table = out.setdefault(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{section} must be a table")
        table[key] = value
    return out


def read_toml(path: str | Path, what: str = "config file") -> dict[str, Any]:
    """A TOML file's data; each way reading it can fail is a ConfigError naming the file as ``what``."""
    p = Path(path)
    try:
        return tomllib.loads(read_text_bounded(p, MAX_TOML_BYTES))
    except InputTooLargeError:
        raise ConfigError(f"{what} {p} is larger than {MAX_TOML_BYTES} bytes: not a scenario or sweep file") from None
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {p}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{what} {p} is not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} {p} is not valid TOML: {exc}") from None
    except RecursionError:  # tomllib parses nested arrays recursively
        raise ConfigError(f"{what} {p} nests too deeply") from None
    except ValueError as exc:  # not TOML's own error: an integer past Python's digit limit
        raise ConfigError(f"{what} {p}: {exc}") from None


def load_config(path: str | Path | None = None, overrides: typing.Iterable[str] = ()) -> Config:
    """Load a TOML scenario (None = the embedded paper default) and apply overrides."""
    data = {} if path is None else read_toml(path)
    p = Path(path) if path is not None else None
    try:
        return config_from_dict(apply_overrides(data, overrides))
    except ConfigError as exc:
        # name where the bad value came from: the file, or the command line
        raise ConfigError(f"{p}: {exc}" if path is not None else str(exc)) from None


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return str(v)


def config_to_toml(config: Config) -> str:
    """The effective configuration as TOML text (round-trips through load_config)."""
    lines: list[str] = []
    for f in dataclasses.fields(config):
        section = getattr(config, f.name)
        lines.append(f"[{f.name}]")
        for sf in dataclasses.fields(section):
            value = getattr(section, sf.name)
            if value is None:  # an optional key left unset: written as a comment, read back as unset
                lines.append(f"# {sf.name}: unset (the default of the profile flown)")
                continue
            lines.append(f"{sf.name} = {_toml_value(value)}")
        lines.append("")
    return "\n".join(lines)
