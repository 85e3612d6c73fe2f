"""The machinery of the options schema: dataclass fields that carry their own help, range and
choices, walked to build every front end (CLI flags, batch-job keys, the add-on's properties)
and to read and write options as plain dicts (JSON, TOML).

An option is a dataclass field made with ``option(...)``; a group is a field whose type is
another options dataclass, made with ``group(...)``. Each leaf has one flat *key*: the group's
``prefix`` plus the field name ('fit_iterations'); keys are unique across the whole schema.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import MISSING, dataclass
from typing import Any

#: how an option is presented by the front ends, with each setting's default (``option``'s **front)
FRONT_END_SETTINGS = {"flag": None, "metavar": None, "aliases": (), "panel_default": None, "advanced": False}


def option(
    default: Any = MISSING,
    *,
    help: str,
    min: float | None = None,
    max: float | None = None,
    choices: tuple | None = None,
    **front: Any,
):
    """A schema field: ``default``, one-line ``help`` (units included), an inclusive ``min``/``max``
    range, ``choices``; and how the front ends present it (FRONT_END_SETTINGS): ``flag``
    overrides the CLI flag ('--fov'), ``metavar`` its placeholder, ``aliases`` are older key
    names still accepted, ``panel_default`` the add-on's value for an optional (None-default)
    number, ``advanced`` puts it under the panel's Advanced box."""
    unknown = set(front) - set(FRONT_END_SETTINGS)
    if unknown:
        raise TypeError(f"option() got unknown settings {sorted(unknown)}; known: {sorted(FRONT_END_SETTINGS)}")
    meta = {"help": help, "min": min, "max": max, "choices": choices} | FRONT_END_SETTINGS | front
    meta["aliases"] = tuple(meta["aliases"])
    if isinstance(default, (list, dict, set)):
        raise TypeError("use a tuple for a sequence default")
    return dataclasses.field(default=default, metadata={"option": meta})


def group(cls, *, help: str, prefix: str = ""):
    """A nested group of options (a dataclass of ``option`` fields); ``prefix`` is put before its
    fields' keys where their names would clash with another group's."""
    return dataclasses.field(default_factory=cls, metadata={"group": {"help": help, "prefix": prefix}})


@dataclass(frozen=True)
class Leaf:
    """One option as the front ends see it: its flat ``key``, the attribute ``path`` from the root,
    its type (``kind``: 'bool', 'int', 'float', 'str' or 'strs' for a tuple of strings), whether
    None is allowed, the default and the field's metadata; ``group`` the group's name ('' at the top)."""

    key: str
    path: tuple[str, ...]
    kind: str
    optional: bool
    default: Any
    meta: dict
    group: str

    @property
    def help(self) -> str:
        return self.meta["help"]

    @property
    def flag(self) -> str:
        """The command line's flag for it: the declared one, else '--' + the key with dashes."""
        return self.meta["flag"] or "--" + self.key.replace("_", "-")

    @property
    def shown_default(self) -> str:
        """The default as a user types it ('none', 'a,b' for a list)."""
        if self.default is None:
            return "none"
        if isinstance(self.default, tuple):
            return ",".join(map(str, self.default))
        return str(self.default).lower() if isinstance(self.default, bool) else str(self.default)

    def coerce(self, value: Any) -> Any:
        """``value`` as this option's type, checked against its range and choices (ValueError
        naming the option otherwise). Strings are parsed: numbers, 'true'/'false', 'a,b' lists."""
        where = f"option {self.key!r}"
        if value is None or (isinstance(value, str) and value.strip().lower() in ("none", "null") and self.optional):
            if not self.optional:
                raise ValueError(f"{where} needs a value")
            return None
        value = _COERCE[self.kind](value, where, self.meta)
        choices = self.meta["choices"]
        if choices is not None:
            bad = [v for v in (value if self.kind == "strs" else (value,)) if v not in choices]
            if bad:
                raise ValueError(f"{where}: {', '.join(map(repr, bad))} is not one of {', '.join(map(str, choices))}")
        return value


_TRUE, _FALSE = ("true", "yes", "on", "1"), ("false", "no", "off", "0")


def _as_bool(value: Any, where: str, meta: dict) -> bool:
    if isinstance(value, str) and value.strip().lower() in _TRUE + _FALSE:
        value = value.strip().lower() in _TRUE
    if not isinstance(value, bool):
        raise ValueError(f"{where} is true or false, got {value!r}")
    return value


def _in_range(value: float, where: str, meta: dict) -> None:
    lo, hi = meta["min"], meta["max"]
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        span = f"{lo if lo is not None else '-inf'}..{hi if hi is not None else 'inf'}"
        raise ValueError(f"{where} must be in {span}, got {value}")


def _as_number(value: Any, where: str, meta: dict, whole: bool = False) -> float | int:
    if isinstance(value, str):
        try:
            value = float(value.strip())
        except ValueError:
            raise ValueError(f"{where} is a number, got {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value:
        raise ValueError(f"{where} is a number, got {value!r}")
    if whole:
        if float(value) != int(value):
            raise ValueError(f"{where} is a whole number, got {value!r}")
        value = int(value)
    else:
        value = float(value)
    _in_range(value, where, meta)
    return value


def _as_text(value: Any, where: str, meta: dict) -> str:
    if hasattr(value, "__fspath__"):
        value = str(value)
    if not isinstance(value, str):
        raise ValueError(f"{where} is text, got {value!r}")
    return value


def _as_numbers(value: Any, where: str, meta: dict) -> tuple[float, ...]:
    if isinstance(value, str):
        value = [v.strip() for v in value.split(",") if v.strip()]
    try:
        value = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{where} is a list of numbers, got {value!r}") from None
    for v in value:
        _in_range(v, where, meta)
    return value


def _as_names(value: Any, where: str, meta: dict) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [v.strip() for v in value.split(",") if v.strip()]
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise ValueError(f"{where} is a list of names, got {value!r}")
    return tuple(value)


#: each option kind's parser and check: (value, where, meta) -> the value as that kind
_COERCE = {
    "bool": _as_bool,
    "int": lambda value, where, meta: _as_number(value, where, meta, whole=True),
    "float": _as_number,
    "str": _as_text,
    "floats": _as_numbers,
    "strs": _as_names,
}


def _kind(tp) -> tuple[str, bool]:
    optional = False
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        optional = type(None) in args
        rest = [a for a in args if a is not type(None)]
        if len(rest) != 1:
            raise TypeError(f"unsupported option type {tp}")
        tp = rest[0]
    if tp is bool:
        return "bool", optional
    if tp is int:
        return "int", optional
    if tp is float:
        return "float", optional
    if tp is str:
        return "str", optional
    if typing.get_origin(tp) is tuple and typing.get_args(tp)[:1] == (str,):
        return "strs", optional
    if typing.get_origin(tp) is tuple and typing.get_args(tp)[:1] == (float,):
        return "floats", optional
    raise TypeError(f"unsupported option type {tp}")


def leaves(cls, _path: tuple[str, ...] = (), _prefix: str = "", _group: str = "") -> list[Leaf]:
    """Every option of the schema rooted at ``cls``, in declaration order."""
    hints = typing.get_type_hints(cls)
    out: list[Leaf] = []
    for f in dataclasses.fields(cls):
        if "group" in f.metadata:
            out += leaves(hints[f.name], _path + (f.name,), _prefix + f.metadata["group"]["prefix"], f.name)
        elif "option" in f.metadata:
            kind, optional = _kind(hints[f.name])
            out.append(
                Leaf(_prefix + f.name, _path + (f.name,), kind, optional, f.default, f.metadata["option"], _group)
            )
        else:
            raise TypeError(f"{cls.__name__}.{f.name} is neither an option() nor a group()")
    keys = [leaf.key for leaf in out]
    if not _path and len(set(keys)) != len(keys):
        raise TypeError(f"duplicate option keys in {cls.__name__}: {sorted({k for k in keys if keys.count(k) > 1})}")
    return out


def groups(cls) -> dict[str, dict]:
    """The top-level groups of ``cls``: name -> {'help', 'prefix'}."""
    return {f.name: f.metadata["group"] for f in dataclasses.fields(cls) if "group" in f.metadata}


def flatten(obj) -> dict[str, Any]:
    """{key: value} of every option of a schema instance."""
    out = {}
    for leaf in leaves(type(obj)):
        value = obj
        for name in leaf.path:
            value = getattr(value, name)
        out[leaf.key] = value
    return out


def to_dict(obj) -> dict[str, Any]:
    """The options as nested plain data (groups as dicts, tuples as lists): JSON and TOML ready."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        out[f.name] = to_dict(value) if "group" in f.metadata else list(value) if isinstance(value, tuple) else value
    return out


def from_dict(cls, data: dict[str, Any], base=None):
    """An instance of ``cls`` from ``base`` (default: the defaults) with ``data`` applied: flat keys
    ('fov_deg', 'fit_iterations'), their aliases, or groups as nested dicts ({'camera': {...}}).
    Strict: an unknown key is a ValueError naming it and listing the allowed ones; every value
    is checked (``Leaf.coerce``) and the dataclasses' own cross-checks run."""
    all_leaves = leaves(cls)
    by_key = {leaf.key: leaf for leaf in all_leaves}
    by_key.update({alias: leaf for leaf in all_leaves for alias in leaf.meta["aliases"]})
    group_prefix = {name: g["prefix"] for name, g in groups(cls).items()}
    flat: dict[str, Any] = {}
    unknown: list[str] = []

    def put(key: str, value: Any, where: str) -> None:
        leaf = by_key.get(key)
        if leaf is None:
            unknown.append(where)
            return
        flat[leaf.key] = leaf.coerce(value)

    for key, value in data.items():
        if key in group_prefix and isinstance(value, dict):
            for sub, v in value.items():
                leaf = by_key.get(group_prefix[key] + sub)
                if leaf is None or leaf.group != key:
                    unknown.append(f"{key}.{sub}")
                else:
                    flat[leaf.key] = leaf.coerce(v)
        else:
            put(key, value, key)
    if unknown:
        raise ValueError(f"unknown option(s) {', '.join(sorted(unknown))}; allowed: {', '.join(sorted(by_key))}")
    values = flatten(base) if base is not None else {leaf.key: leaf.default for leaf in all_leaves}
    values.update(flat)
    return _build(cls, values)


def _build(cls, values: dict[str, Any], _prefix: str = ""):
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if "group" in f.metadata:
            kwargs[f.name] = _build(hints[f.name], values, _prefix + f.metadata["group"]["prefix"])
        else:
            kwargs[f.name] = values[_prefix + f.name]
    return cls(**kwargs)


class OptionGroup:
    """Base of the options dataclasses: every field is checked on construction (``validate``);
    a subclass with cross-field checks calls ``super().__post_init__()`` first."""

    def __post_init__(self):
        validate(self)


def validate(obj) -> None:
    """Check every option of ``obj`` (its own level, groups check themselves): for __post_init__."""
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        if "option" in f.metadata:
            kind, optional = _kind(hints[f.name])
            leaf = Leaf(f.name, (f.name,), kind, optional, f.default, f.metadata["option"], "")
            setattr(obj, f.name, leaf.coerce(getattr(obj, f.name)))
