"""Typed, frozen configuration read from YAML.

Every file is read with ``yaml.safe_load`` and turned into frozen dataclasses by one generic
builder, so that every error says the same four things: the file, the key path, the value and
what was expected. Unknown keys are errors. Dataclasses may define ``check(self)`` that raises
:class:`FieldError` for cross-field rules; the builder adds file and key path.
"""
from __future__ import annotations

import dataclasses
import types
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

import yaml


class ConfigError(ValueError):
    """A configuration value is wrong. The message names file, key path, value, expectation."""


class FieldError(ValueError):
    """Raised by ``check()``: ``key`` is relative to the dataclass being checked."""

    def __init__(self, key: str, value: Any, expected: str):
        super().__init__(f"{key}: {value!r}: expected {expected}")
        self.key, self.value, self.expected = key, value, expected


class Sources:
    """Where each key path came from: a file, or a command-line override."""

    def __init__(self, default: str):
        self.default = default
        self.by_prefix: dict[str, str] = {}

    def set(self, keypath: str, source: str) -> None:
        self.by_prefix[keypath] = source

    def of(self, keypath: str) -> str:
        best, best_len = self.default, -1
        for prefix, src in self.by_prefix.items():
            if _under(keypath, prefix) and len(prefix) > best_len:
                best, best_len = src, len(prefix)
        # a value checked as a whole (e.g. the stabilizer's poles) may come from overrides below it
        below = [src for prefix, src in self.by_prefix.items() if prefix != keypath and _under(prefix, keypath) and src.startswith("--set")]
        if below:
            best += " (with " + ", ".join(below) + ")"
        return best


def _under(keypath: str, prefix: str) -> bool:
    return keypath == prefix or keypath.startswith(prefix + ".") or keypath.startswith(prefix + "[")


def error(sources: Sources, keypath: str, value: Any, expected: str) -> ConfigError:
    shown = value if not isinstance(value, str) else repr(value)
    return ConfigError(f"{sources.of(keypath)}: {keypath or '<top>'}: {shown}: expected {expected}")


def load_yaml(path: Path) -> Any:
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None


def _describe(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (Union, types.UnionType):
        return " or ".join(_describe(a) for a in get_args(tp))
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_describe(args[0])}"
        return f"a list of {len(args)} values"
    if tp is type(None):
        return "null"
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if dataclasses.is_dataclass(tp):
        return f"a mapping ({tp.__name__})"
    if tp is dict or get_origin(tp) is dict:
        return "a mapping"
    return str(tp)


def build(tp: Any, value: Any, keypath: str, sources: Sources) -> Any:
    """Convert plain YAML data into ``tp``; raise ConfigError naming where and what."""
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        last: ConfigError | None = None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return build(arg, value, keypath, sources)
            except ConfigError as exc:
                last = exc
        if len([a for a in args if a is not type(None)]) == 1 and last is not None:
            raise last
        raise error(sources, keypath, value, _describe(tp))
    if origin is Literal:
        if value in get_args(tp):
            return value
        raise error(sources, keypath, value, _describe(tp))
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise error(sources, keypath, value, _describe(tp))
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(build(args[0], v, f"{keypath}[{i}]", sources) for i, v in enumerate(value))
        if len(value) != len(args):
            raise error(sources, keypath, value, _describe(tp))
        return tuple(build(a, v, f"{keypath}[{i}]", sources) for i, (a, v) in enumerate(zip(args, value)))
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise error(sources, keypath, value, "a number")
        if value != value or value in (float("inf"), float("-inf")):
            raise error(sources, keypath, value, "a finite number")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise error(sources, keypath, value, "an integer")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise error(sources, keypath, value, "true or false")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise error(sources, keypath, value, "a string")
        return value
    if tp is dict or origin is dict:
        if not isinstance(value, dict):
            raise error(sources, keypath, value, "a mapping")
        return dict(value)
    if dataclasses.is_dataclass(tp):
        return build_dataclass(tp, value, keypath, sources)
    raise TypeError(f"unsupported config type {tp!r}")


def build_dataclass(cls: type, value: Any, keypath: str, sources: Sources) -> Any:
    if value is None:
        value = {}
    if not isinstance(value, dict):
        raise error(sources, keypath, value, f"a mapping ({cls.__name__})")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    prefix = f"{keypath}." if keypath else ""
    unknown = [k for k in value if k not in fields]
    if unknown:
        k = unknown[0]
        raise error(sources, f"{prefix}{k}", value[k], "no such key (known keys: " + ", ".join(fields) + ")")
    kwargs = {}
    for name, f in fields.items():
        if name in value:
            kwargs[name] = build(hints[name], value[name], f"{prefix}{name}", sources)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise error(sources, f"{prefix}{name}", "<missing>", f"{_describe(hints[name])} (required)")
    obj = cls(**kwargs)
    check = getattr(obj, "check", None)
    if check is not None:
        try:
            check()
        except FieldError as exc:
            raise error(sources, f"{prefix}{exc.key}", exc.value, exc.expected) from None
    return obj


def positive(obj: Any, *names: str) -> None:
    """FieldError unless every named field is > 0."""
    for name in names:
        v = getattr(obj, name)
        if not v > 0:
            raise FieldError(name, v, "a positive number")


def to_plain(obj: Any) -> Any:
    """Dataclasses back to plain YAML-able data (for logs and metadata)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    return obj


def apply_override(tree: dict, assignment: str, sources: Sources) -> None:
    """Apply one ``dotted.key=value`` override; the value is parsed as YAML (500 -> int)."""
    if "=" not in assignment:
        raise ConfigError(f"--set {assignment}: expected KEY=VALUE, e.g. controller.rate_hz=500")
    key, raw = assignment.split("=", 1)
    key = key.strip()
    parts = key.split(".")
    if not key or any(not p for p in parts):
        raise ConfigError(f"--set {assignment}: {key!r}: expected a dotted key such as initial.vx")
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        value = raw
    node = tree
    for i, part in enumerate(parts[:-1]):
        nxt = node.get(part) if isinstance(node, dict) else None
        if nxt is None:
            nxt = {}
            node[part] = nxt
        if not isinstance(nxt, dict):
            raise ConfigError(f"--set {assignment}: {'.'.join(parts[:i + 1])} is not a mapping")
        node = nxt
    node[parts[-1]] = value
    sources.set(key, f"--set {assignment}")

