"""Strict loading of typed dataclasses from TOML/JSON dictionaries.

``from_dict(cls, data, file, key)`` builds a (frozen) dataclass from a mapping:
unknown keys are errors (with a close-match suggestion), values are checked
against the field's type (float, int, bool, str, tuple[float, ...], Literal,
nested dataclasses, lists of dataclasses, optional values), and every error is
an :class:`InputError` naming the file and the dotted key.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

from .errors import InputError

T = TypeVar("T")


#: the largest scenario or terrain file read (bytes): larger is refused, not read
MAX_INPUT_BYTES = 16 * 1024 * 1024


def read_input_bytes(path: str | Path, what: str = "") -> bytes:
    """An input file's bytes: a regular file of at most MAX_INPUT_BYTES (at most that many
    are read: /dev/zero is refused, not read forever); else an InputError. ``what`` (e.g.
    "terrain map") words the error of a file that cannot be read."""
    path = Path(path)
    try:
        if path.exists() and not path.is_file():
            raise InputError(str(path), "", "not a regular file")
        with path.open("rb") as fh:
            data = fh.read(MAX_INPUT_BYTES + 1)
    except FileNotFoundError as exc:
        if what:
            raise InputError(str(path), "", f"cannot read {what}: {exc.strerror}") from None
        raise InputError(str(path), "", "file not found") from None
    except OSError as exc:
        raise InputError(str(path), "", f"cannot read{' ' + what if what else ''}: "
                         f"{exc.strerror or exc}") from None
    if len(data) > MAX_INPUT_BYTES:
        raise InputError(str(path), "", f"larger than {MAX_INPUT_BYTES >> 20} MB: not a "
                         "scenario or terrain file")
    return data


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file (:func:`read_input_bytes`); non-UTF-8 text or a syntax error is an
    InputError."""
    path = Path(path)
    data = read_input_bytes(path)
    try:
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise InputError(str(path), "", f"not UTF-8 text (byte {exc.start}): TOML files are "
                         "UTF-8") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(str(path), "", f"TOML syntax error: {exc}") from None


def _join(key: str, sub: str | int) -> str:
    if isinstance(sub, int):
        return f"{key}[{sub}]"
    return f"{key}.{sub}" if key else sub


def _suggest(name: str, options: typing.Iterable[str]) -> str:
    close = difflib.get_close_matches(name, list(options), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _convert(tp: Any, value: Any, file: str, key: str) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        kinds = [a for a in args if a is not type(None)]
        if len(kinds) == 1:  # an optional value: its own error, with its own key
            return _convert(kinds[0], value, file, key)
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, file, key)
            except InputError as exc:
                errors.append(exc.message)
        raise InputError(file, key, " or ".join(errors))
    if origin is Literal:
        options = get_args(tp)
        if value not in options:
            raise InputError(
                file, key, f"must be one of {', '.join(map(repr, options))}, got {value!r}"
                + (_suggest(value, map(str, options)) if isinstance(value, str) else "")
            )
        return value
    if dataclasses.is_dataclass(tp):
        return from_dict(typing.cast("type[Any]", tp), value, file, key)
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise InputError(file, key, f"must be a list, got {type(value).__name__} {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, file, _join(key, i)) for i, v in enumerate(value))
        if len(value) != len(args):
            raise InputError(file, key, f"must have {len(args)} entries, got {len(value)}")
        pairs = enumerate(zip(args, value, strict=True))
        return tuple(_convert(a, v, file, _join(key, i)) for i, (a, v) in pairs)
    if tp is bool:
        if not isinstance(value, bool):
            raise InputError(file, key, f"must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(file, key, f"must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(file, key, f"must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise InputError(file, key, f"must be finite, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise InputError(file, key, f"must be a string, got {value!r}")
        return value
    raise TypeError(f"config: unsupported field type {tp!r} at {key}")


def from_dict(cls: type[T], data: Any, file: str, key: str = "") -> T:
    """Build dataclass ``cls`` from mapping ``data``; strict on keys and types."""
    if not isinstance(data, dict):
        raise InputError(file, key or "<top>", f"must be a table, got {type(data).__name__}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(typing.cast(Any, cls)) if f.init}
    for name in data:
        if name not in fields:
            raise InputError(
                file, _join(key, name), "unknown key" + _suggest(name, fields)
                + f"; valid keys: {', '.join(fields)}"
            )
    kwargs = {}
    for name, field in fields.items():
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], file, _join(key, name))
        elif field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
            raise InputError(file, _join(key, name), "required key is missing")
    return cls(**kwargs)


def to_dict(obj: Any) -> Any:
    """Dataclass (nested) -> plain dict/list values, for archiving the resolved scenario."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    return obj
