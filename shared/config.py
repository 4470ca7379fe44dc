"""Typed settings from a file plus environment overrides, validated before anything opens.

A settings file is TOML (``.toml``) or JSON (``.json``). Environment variables
``<PREFIX>__A__B=value`` override field ``a.b``; the value is parsed as JSON when it can be
(``5``, ``true``, ``["x"]``) and taken as a string otherwise. A bad value fails with the
field's dotted name and what was expected (STYLE §2).
"""

from __future__ import annotations

import json
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

S = TypeVar("S", bound=BaseModel)


class ConfigError(ValueError):
    """A settings file or override is unreadable or invalid."""


def read_file(path: str | Path) -> dict[str, Any]:
    """Parse a TOML or JSON settings file into a dict."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file {p} does not exist (looked at {p.resolve()})")
    try:
        text = p.read_text(encoding="utf-8")
        if p.suffix == ".json":
            data = json.loads(text)
        elif p.suffix == ".toml":
            data = tomllib.loads(text)
        else:
            raise ConfigError(f"config file {p} must end in .toml or .json")
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config file {p} is not valid {p.suffix[1:].upper()}: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {p} must hold a table/object at the top level")
    return data


def env_overrides(prefix: str, environ: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Nested dict from ``PREFIX__A__B=value`` variables."""
    environ = os.environ if environ is None else environ
    head = prefix.upper() + "__"
    out: dict[str, Any] = {}
    for name, raw in environ.items():
        if not name.upper().startswith(head):
            continue
        path = [part.lower() for part in name[len(head):].split("__") if part]
        if not path:
            continue
        try:
            value: Any = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        node = out
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"environment variable {name} conflicts with another override")
        node[path[-1]] = value
    return out


def set_overrides(pairs: list[str]) -> dict[str, Any]:
    """Nested dict from command-line ``a.b=value`` pairs (values parsed like env overrides)."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set expects key=value, got {pair!r}")
        try:
            value: Any = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        node = out
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return out


def deep_merge(base: dict[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Recursive dict merge; ``override`` wins. Neither input is modified."""
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), dict):
            merged[key] = deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def load_settings(
    model: type[S],
    path: str | Path | None = None,
    env_prefix: str | None = None,
    overrides: Mapping[str, Any] | None = None,
    environ: Mapping[str, str] | None = None,
) -> S:
    """Build ``model`` from defaults ← file ← environment ← explicit overrides."""
    data: dict[str, Any] = read_file(path) if path else {}
    if env_prefix:
        data = deep_merge(data, env_overrides(env_prefix, environ))
    if overrides:
        data = deep_merge(data, overrides)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        source = str(path) if path else "built-in defaults"
        raise ConfigError(format_validation_error(exc, source=f"{source} + environment and --set overrides")) from None


def format_validation_error(exc: ValidationError, source: str) -> str:
    """One line per bad field: dotted name, the problem, the value given."""
    lines = [f"invalid settings ({source}):"]
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "<root>"
        given = err.get("input")
        shown = "" if isinstance(given, dict) else f" (got {given!r})"
        lines.append(f"  {loc}: {err['msg']}{shown}")
    return "\n".join(lines)
