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

from pydantic import BaseModel, BeforeValidator, ValidationError

from shared.settings_tree import TaggedUnion, follow, merge_layer, resolve, unknown_key_hint


def false_is_none(value: Any) -> Any:
    """A setting's ``false`` in a file as None (off, per frame...): TOML has no null."""
    return None if value is False else value


#: For an optional settings block: ``Annotated[X | None, FALSE_IS_NONE]`` takes ``false`` in a file as None.
FALSE_IS_NONE = BeforeValidator(false_is_none)

S = TypeVar("S", bound=BaseModel)


class ConfigError(ValueError):
    """A settings file or override is unreadable or invalid."""


#: The top-level keys every service's settings file may hold (``shared.runtime.ServiceSettings``),
#: for the offline tools' sections of those files (their ``service_keys``); a test keeps them equal.
SERVICE_KEYS = frozenset({"robot_id", "bus", "heartbeat_hz", "stall_s", "log_level", "max_payload_bytes"})


def folder_problem(folder: Path) -> str | None:
    """None when ``folder`` can be created and written to, else why not (the OS's words).

    For the checks before anything opens (a settings model's ``preflight``, a tool's ``--out``):
    creates the folder, as the program would a moment later.
    """
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".biomow-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        return f"{folder} is not a writable folder: {exc.strerror or exc}"
    return None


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
    hints: Mapping[str, str] | None = None,
    looks_like: Mapping[type[BaseModel], str] | None = None,
) -> S:
    """Build ``model`` from defaults ← file ← environment ← explicit overrides.

    Each layer is merged into what is below it (:func:`shared.settings_tree.merge_layer`): a
    partial table keeps the rest, also inside a tagged union. Unknown keys are refused with the
    key most likely meant. A model that reads part of another program's file (an offline tool
    reading the density service's settings) lists that program's other top-level keys in a
    ``service_keys`` class attribute: the file may hold them (they are not the model's to
    check), ``--set`` and the environment may not (they would change nothing).

    Args:
        hints: dotted key → why it is not a setting here and what to do instead, shown for that
            unknown key (e.g. a tool's own flag).
        looks_like: other such models → the fix, for a file that is one of theirs given by
            mistake (the embedder's file where the density's is read): refused in one line.
    """
    foreign: frozenset[str] = getattr(model, "service_keys", frozenset())
    data = read_file(path) if path else {}
    for other, fix in (looks_like or {}).items():
        if path and (wrong := _wrong_file(Path(path), data, model, other)):
            raise ConfigError(f"{wrong}: {fix}")
    data = {k: v for k, v in data.items() if k not in foreign}
    layers = [env_overrides(env_prefix, environ) if env_prefix else {}, dict(overrides or {})]
    for layer in layers:
        if used := sorted(foreign & set(layer)):
            owner = getattr(model, "service", "another program")
            raise ConfigError(
                f"{', '.join(used)}: {'a setting' if len(used) == 1 else 'settings'} of {owner}, which this tool does not use"
            )
    merged: dict[str, Any] = {}
    for layer in (data, *layers):
        merged = merge_layer(model, merged, layer)
    try:
        return model.model_validate(merged)
    except ValidationError as exc:
        source = " + ".join([str(path) if path else "built-in defaults", *(["environment and --set overrides"] if env_prefix else
                                                                            ["--set overrides"] if overrides else [])])
        raise ConfigError(format_validation_error(exc, source=source, model=model, hints=hints)) from None


def _keys_of(model: type[BaseModel]) -> set[str]:
    return set(model.model_fields) | set(getattr(model, "service_keys", ()))


def _wrong_file(path: Path, data: Mapping[str, Any], model: type[BaseModel], other: type[BaseModel]) -> str | None:
    """What ``data`` looks like when it is ``other``'s file rather than ``model``'s; None when it is not."""
    strange = set(data) - _keys_of(model)
    if not strange or not set(data) <= _keys_of(other) or not strange & set(other.model_fields):
        return None
    telling = ", ".join(sorted(strange & set(other.model_fields)))
    return (f"{path} looks like the settings file of {getattr(other, 'service', other.__name__)} (it has {telling}), "
            f"not of {getattr(model, 'service', model.__name__)}")


def format_validation_error(
    exc: ValidationError, source: str, model: type[BaseModel] | None = None, hints: Mapping[str, str] | None = None
) -> str:
    """One line per bad field: dotted name, the problem, the value given.

    With ``model``, a tagged union (a backend chosen by ``type``, a τ ``rule``) missing or
    misnaming its tag is told which tag to add and the values it may take — pydantic's own
    "Unable to extract tag using discriminator" names neither — and the union's tag is left
    out of dotted names (``relay.line``, not ``relay.gpiod.line``), so they match the file. An
    unknown key is named with the key it most likely meant (or its entry in ``hints``).
    """
    lines = [f"invalid settings ({source}):"]
    for err in exc.errors():
        union, parts = resolve(model, err["loc"]) if model is not None else (None, list(err["loc"]))
        loc = ".".join(str(p) for p in parts) or "<root>"
        given = err.get("input")
        if err["type"] == "extra_forbidden" and model is not None:
            lines.append(f"  {loc}: {unknown_key_hint(model, err['loc'], hints)}")
            continue
        if err["type"] == "missing" and model is not None and (what := _description(model, err["loc"])):
            lines.append(f"  {loc}: Field required — {what}")
            continue
        noun = next((str(p).replace("_", " ") for p in reversed(parts) if isinstance(p, str)), "settings")
        hint = _union_hint(union, loc, noun, err["type"], given) if union is not None else None
        if hint is not None:
            lines.append(f"  {loc}: {hint}")
            continue
        shown = "" if isinstance(given, dict) else f" (got {given!r})"
        lines.append(f"  {loc}: {err['msg'].removeprefix('Value error, ')}{shown}")  # a validator's own message
    return "\n".join(lines)


def _description(model: type[BaseModel], loc: tuple[int | str, ...]) -> str | None:
    """The description of the field at ``loc`` (what a required setting wants), None without one."""
    parent = follow(model, loc[:-1])
    if parent is None or not isinstance(parent.tp, type) or not issubclass(parent.tp, BaseModel):
        return None
    field = parent.tp.model_fields.get(str(loc[-1]))
    return field.description if field is not None else None


def _either(options: list[str]) -> str:
    return options[0] if len(options) == 1 else f"{', '.join(options[:-1])} or {options[-1]}"


def _union_hint(union: TaggedUnion, loc: str, noun: str, kind: str, given: Any) -> str | None:
    """What to write so the union at ``loc`` knows which member it is; None for other errors."""
    tags = list(union.members)
    choices = _either([f'`{union.field} = "{t}"`' for t in tags])
    if kind == "union_tag_not_found" and isinstance(given, dict):
        keys = [str(k) for k in given]
        if not keys:
            return f"add {choices} (the kind of {noun}) — an empty `{loc}` does not say which"
        said = _either([f"`{loc}.{k}`" for k in keys])
        fits = [f'{union.field} "{t}"' for t, m in union.members.items() if all(k in m.model_fields for k in keys)]
        known = ""
        if 0 < len(fits) < len(tags):
            known = f"; {', '.join(keys)} {'is a setting' if len(keys) == 1 else 'are settings'} of {_either(fits)}"
        return f"add {choices} (the kind of {noun}) — {said} alone does not say which{known}"
    if kind == "union_tag_invalid" and isinstance(given, dict):
        return f"{union.field} = {json.dumps(given.get(union.field))} is not a kind of {noun}; use {choices}"
    if kind in {"model_attributes_type", "model_type", "dict_type"} and not isinstance(given, dict):
        example = f"{loc}.{union.field}={given}" if str(given) in union.members else f"{loc}.{union.field}={tags[0]}"
        return f"expected a table naming the kind of {noun} with {choices}, e.g. --set {example} (got {given!r})"
    return None
