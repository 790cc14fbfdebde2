"""Recipes: the TOML files under ``configs/`` that reproduce a shipped policy with one command.

A recipe has one table per config dataclass it sets (``[network]``, ``[offpolicy]``, …) and a
``[run]`` table of the command's own settings (``algo``, ``steps``, ``seed``, ``init``, …)::

    marineformer train --config configs/mf-sac.toml --out runs/mf-sac
    marineformer train --config configs/mf-sac.toml --set offpolicy.batch=64 --out runs/x

``--set TABLE.KEY=VALUE`` overrides one value (parsed as TOML, so ``true``, ``1e-3`` and
``"text"`` mean what they say; a bare word is taken as a string). Every key is checked against
its dataclass: an unknown key, a wrong type or a value out of range is one error naming it.
The options of a dataclass and their help come from its fields and their comments
(:func:`field_help`), so defaults, help and validation have one source.
"""

from __future__ import annotations

import dataclasses
import inspect
import io
import tokenize
import types
import typing
from pathlib import Path
from typing import Any

import tomllib

from marineformer.errors import ConfigError

__all__ = ["load_recipe", "apply_sets", "field_help", "build_dataclass", "describe_fields", "reward_config"]


def load_recipe(path: Path | str) -> dict[str, Any]:
    """Parse a TOML recipe; a missing file or bad TOML is one ConfigError."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"recipe {p} does not exist: pass a file of configs/ (e.g. configs/mf-sac.toml)")
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"recipe {p} is not valid TOML: {exc}") from exc


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word: a string


def apply_sets(recipe: dict[str, Any], sets: list[str]) -> dict[str, Any]:
    """A copy of ``recipe`` with each ``TABLE.KEY=VALUE`` of ``sets`` applied."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in recipe.items()}
    for item in sets:
        key, sep, value = item.partition("=")
        table, dot, name = key.strip().partition(".")
        if not sep or not dot or not table or not name:
            raise ConfigError(f"--set {item!r}: write TABLE.KEY=VALUE, e.g. --set offpolicy.batch=64")
        out.setdefault(table, {})[name] = _parse_value(value.strip())
    return out


def field_help(cls: type) -> dict[str, str]:
    """The trailing ``# comment`` of each field line in the dataclass's source."""
    try:
        src = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    names = {f.name for f in dataclasses.fields(cls)}
    out: dict[str, str] = {}
    line_field: dict[int, str] = {}
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.NAME and tok.string in names and tok.start[1] == 4:
            line_field.setdefault(tok.start[0], tok.string)
        elif tok.type == tokenize.COMMENT and tok.start[0] in line_field:
            out[line_field[tok.start[0]]] = tok.string.lstrip("#").strip()
    return out


def _check_type(table: str, name: str, value: Any, hint: Any) -> Any:
    """``value`` as the field's type (an int where a float is wanted is fine); else ConfigError."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _check_type(table, name, value, a)
            except ConfigError as exc:
                errors.append(exc)
        raise errors[0] if errors else ConfigError(f"{table}.{name}: unsupported type")
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{table}.{name}={value!r} should be a list")
        inner = args[0] if args else Any
        items = [_check_type(table, name, v, inner) for v in value]
        return tuple(items) if origin is tuple else items
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{table}.{name}={value!r} should be true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{table}.{name}={value!r} should be an integer")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{table}.{name}={value!r} should be a number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{table}.{name}={value!r} should be a string")
        return value
    return value


def build_dataclass(cls: type, table: str, values: dict[str, Any], base: Any = None) -> Any:
    """``cls`` (or ``base`` replaced) with ``values``, every key and type checked, then validated."""
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - fields)
    if unknown:
        raise ConfigError(f"[{table}] has unknown keys {unknown}; known: {sorted(fields)}")
    checked = {k: _check_type(table, k, v, hints[k]) for k, v in values.items()}
    obj = dataclasses.replace(base, **checked) if base is not None else cls(**checked)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        try:
            out = validate()
        except ConfigError as exc:
            raise ConfigError(f"[{table}] {exc}") from exc
        obj = out if out is not None else obj
    return obj


def describe_fields(cls: type, table: str) -> str:
    """One line per field: ``table.name = default  (help)``: the epilog of a command's --help."""
    helps = field_help(cls)
    lines = []
    for f in dataclasses.fields(cls):
        default = (
            f.default
            if f.default is not dataclasses.MISSING
            else (
                f.default_factory() if f.default_factory is not dataclasses.MISSING else None  # type: ignore[misc]
            )
        )
        lines.append(
            f"  {table}.{f.name} = {default!r}" + (f"  ({helps[f.name]})" if f.name in helps else "")
        )
    return "\n".join(lines)


def reward_config(recipe: dict[str, Any]) -> Any:
    """The recipe's ``[reward]`` table (the reward terms' switches and weights, docs/spec.md §6) over
    the default :class:`~marineformer.config.RewardConfig`, or None without one (ablations)."""
    from marineformer.config import RewardConfig

    values = recipe.get("reward")
    if not values:
        return None
    return build_dataclass(RewardConfig, "reward", dict(values), base=RewardConfig())
