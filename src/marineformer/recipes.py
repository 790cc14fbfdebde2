"""Recipes: the TOML files under ``configs/`` that reproduce a shipped policy with one command.

A recipe has one table per config dataclass it sets (``[network]``, ``[offpolicy]``, …) and a
``[run]`` table of the command's own settings (``algo``, ``steps``, ``seed``, ``init``, …)::

    marineformer train --config configs/mf-sac.toml --out runs/mf-sac
    marineformer train --config configs/mf-sac.toml --set offpolicy.batch=64 --out runs/x

``--set TABLE.KEY=VALUE`` overrides one value (parsed as TOML, so ``true``, ``1e-3`` and
``"text"`` mean what they say; a bare word is taken as a string). A recipe may start from another:
a top-level ``base = "m-dqn.toml"`` (a path relative to the recipe) loads that one first and
merges this one's tables over it, key by key. Every key is checked against
its dataclass (:func:`build_dataclass`): an unknown key, a wrong type or a value out of range is
one error naming it; :func:`check_layout` checks the tables and the ``[run]`` keys.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import inspect
import io
import tokenize
import types
import typing
from pathlib import Path
from typing import Any

import tomllib

from marineformer.errors import ConfigError

__all__ = [
    "add_config_options",
    "config_options",
    "field_docs",
    "load_recipe",
    "apply_sets",
    "check_layout",
    "build_dataclass",
    "reward_config",
    "sensor_config",
    "add_recipe_options",
]


def load_recipe(path: Path | str, _seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """Parse a TOML recipe (and its ``base`` chain); a missing file, bad TOML or a base cycle is one ConfigError."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"recipe {p} does not exist: pass a file of configs/ (e.g. configs/mf-sac.toml)")
    try:
        recipe = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"recipe {p} is not valid TOML: {exc}") from exc
    base = recipe.pop("base", None)
    if base is None:
        return recipe
    if not isinstance(base, str):
        raise ConfigError(f"recipe {p}: base={base!r} should be a recipe's path (a string)")
    base_path = (p.parent / base).resolve()
    if base_path in _seen or base_path == p.resolve():
        raise ConfigError(f"recipe {p}: base {base} leads back to itself")
    out = load_recipe(base_path, (*_seen, p.resolve()))
    for table, values in recipe.items():
        if isinstance(values, dict) and isinstance(out.get(table), dict):
            out[table] = {**out[table], **values}
        else:
            out[table] = values
    return out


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


def check_layout(
    recipe: dict[str, Any],
    algo_table: str,
    run_keys: set[str] | frozenset[str],
    *,
    other_tables: tuple[str, ...] = ("network", "reward", "sensors"),
) -> dict[str, Any]:
    """The recipe's tables are [run], ``[algo_table]``, ``other_tables`` ([network], [reward] and [sensors]
    unless given, e.g. ``("oracle", "network", "sensors")`` for distill) and [notes], and its [run] keys are
    among ``run_keys``; returns the [run] table. Anything else is one ConfigError."""
    tables = ["run", algo_table, *other_tables]
    unknown = sorted(set(recipe) - {*tables, "notes"})
    if unknown:
        use = ", ".join(f"[{t}]" for t in tables)
        raise ConfigError(f"recipe tables {unknown} are unknown: use {use} (and [notes])")
    run = recipe.get("run", {})
    if not isinstance(run, dict):
        raise ConfigError("[run] should be a table")
    bad = sorted(set(run) - set(run_keys))
    if bad:
        raise ConfigError(f"[run] has unknown keys {bad}; known: {sorted(run_keys)}")
    return dict(run)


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


def reward_config(recipe: dict[str, Any]) -> Any:
    """The recipe's ``[reward]`` table (the reward terms' switches and weights, docs/spec.md §6) over
    the default :class:`~marineformer.config.RewardConfig`, or None without one (ablations)."""
    from marineformer.config import RewardConfig

    values = recipe.get("reward")
    if not values:
        return None
    return build_dataclass(RewardConfig, "reward", dict(values), base=RewardConfig())


def sensor_config(recipe: dict[str, Any]) -> Any:
    """The recipe's ``[sensors]`` table (e.g. ``memory = true``: the episode's maps as observation
    features, docs/spec.md §8b) over the default :class:`~marineformer.config.SensorConfig`, or None
    without one."""
    from marineformer.config import SensorConfig

    values = recipe.get("sensors")
    if not values:
        return None
    if not isinstance(values, dict):
        raise ConfigError("[sensors] should be a table")
    return build_dataclass(SensorConfig, "sensors", dict(values), base=SensorConfig())


def add_recipe_options(parser: Any, recipe_help: str, set_example: str) -> None:
    """``--config FILE`` and the repeatable ``--set TABLE.KEY=VALUE`` of a command that reads recipes."""
    parser.add_argument("--config", type=Path, default=None, help=recipe_help)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="TABLE.KEY=VALUE",
        help=f"override one recipe value, e.g. {set_example} (repeatable; default: none)",
    )


# --------------------------------------------------------------------------- options from dataclasses


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """Each field's comment in ``cls``'s source: the one on its line, else the comment lines just
    above it (the dataclasses document their fields that way; one source for code and ``--help``)."""
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    names = {f.name for f in dataclasses.fields(cls)}
    inline: dict[int, str] = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            inline[tok.start[0]] = tok.string.lstrip("#").strip()
    lines = source.splitlines()
    docs: dict[str, str] = {}
    block: list[str] = []
    for no, line in enumerate(lines, 1):
        text = line.strip()
        if text.startswith("#"):
            block.append(text.lstrip("#").strip())
            continue
        name = text.split(":", 1)[0].strip() if ":" in text else ""
        if name in names and name not in docs and not text.startswith(("def ", "@")):
            doc = inline.get(no) or " ".join(block)
            if doc and "fmt:" not in doc:
                docs[name] = doc
        block = []
    return docs


def _option_type(hint: Any) -> Any:
    """(argparse type, choices-free) of a field's type hint, or None for one the command line cannot give."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return _option_type(args[0]) if len(args) == 1 else None
    if hint in (int, float, str):
        return hint
    if hint is bool:
        return bool
    if origin is tuple and typing.get_args(hint)[-1:] == (Ellipsis,) and typing.get_args(hint)[0] is int:
        return "int-list"
    return None


def _int_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: give whole numbers separated by commas") from exc


def add_config_options(
    parser: Any,
    cls: type,
    table: str,
    names: typing.Iterable[str] | None = None,
    aliases: dict[str, str] | None = None,
    dests: dict[str, str] | None = None,
) -> list[str]:
    """One option per field of the config dataclass ``cls`` (``names``: those fields, default every
    field the command line can give): ``--field-name`` (plus ``aliases[field]``), typed from the
    field, its help the field's comment (:func:`field_docs`) and its default the dataclass's.
    Options default to None (not given): the recipe's or the dataclass's value stands; the values
    are checked by :func:`build_dataclass`. Returns the fields added (read back with
    :func:`config_options`)."""
    hints = typing.get_type_hints(cls)
    defaults = cls()
    docs = field_docs(cls)
    aliases = aliases or {}
    dests = dests or {}
    added = []
    for f in dataclasses.fields(cls):
        if names is not None and f.name not in names:
            continue
        kind = _option_type(hints[f.name])
        if kind is None:
            if names is not None:
                raise TypeError(f"{cls.__name__}.{f.name}: no command-line form for {hints[f.name]}")
            continue
        default = getattr(defaults, f.name)
        shown = (",".join(map(str, default)) or "none") if isinstance(default, tuple) else default
        what = docs.get(f.name, f.name.replace("_", " "))
        flags = ["--" + f.name.replace("_", "-")]
        if f.name in aliases:
            flags.insert(0, aliases[f.name])
        kwargs: dict[str, Any] = {
            "default": None,
            "dest": dests.get(f.name, f"{table}.{f.name}"),
            "help": f"{what} ({table}.{f.name}; default {shown})".replace("%", "%%"),
        }
        if kind is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif kind == "int-list":
            kwargs.update(type=_int_list, metavar="N,N,...")
        else:
            kwargs.update(type=kind, metavar={int: "N", float: "X", str: "TEXT"}[kind])
        parser.add_argument(*flags, **kwargs)
        added.append(f.name)
    return added


def config_options(
    args: Any, table: str, names: typing.Iterable[str], dests: dict[str, str] | None = None
) -> dict[str, Any]:
    """The options of :func:`add_config_options` that were given, as ``{field: value}``."""
    dests = dests or {}
    out = {}
    for name in names:
        value = getattr(args, dests.get(name, f"{table}.{name}"), None)
        if value is not None:
            out[name] = value
    return out
