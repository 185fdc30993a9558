"""JSON schemas of the flight-recorder channels.

Our own schemas are ``rtctl.<Name>.json`` here; the Foxglove well-known ones are stored as
published (npm ``@foxglove/schemas`` 2.1.0, MIT licence) under ``foxglove/<Name>.json`` so that
Foxglove and PlotJuggler recognise them by name and the tests can validate against them.
"""
from __future__ import annotations

import functools
import json
from pathlib import Path

_DIR = Path(__file__).resolve().parent


def path(name: str) -> Path:
    """File of schema ``name`` ("rtctl.Tick" or "foxglove.Log")."""
    pkg, _, short = name.partition(".")
    if pkg == "foxglove":
        return _DIR / "foxglove" / f"{short}.json"
    return _DIR / f"{name}.json"


@functools.lru_cache(maxsize=None)
def schema_bytes(name: str) -> bytes:
    """Schema as stored (compact), the bytes that go into the MCAP Schema record."""
    return json.dumps(load(name), separators=(",", ":")).encode()


def load(name: str) -> dict:
    """Schema ``name`` as a dict (a fresh copy each call)."""
    try:
        return json.loads(path(name).read_text())
    except FileNotFoundError:
        raise KeyError(f"no bundled schema {name!r}") from None


def names() -> list[str]:
    """All bundled schema names."""
    own = sorted(p.stem for p in _DIR.glob("rtctl.*.json"))
    return own + sorted(f"foxglove.{p.stem}" for p in (_DIR / "foxglove").glob("*.json"))


def validator(name_or_schema):
    """A jsonschema validator (draft 2020-12) for a bundled schema name or a schema dict,
    that lets ``null`` through where the field says ``"nullable": true``.

    Why the annotation rather than ``"type": ["number", "null"]``: Foxglove's JSON-schema
    parser takes exactly one type per field and rejects the whole channel otherwise.
    """
    import jsonschema

    base = jsonschema.Draft202012Validator
    type_check = base.VALIDATORS["type"]

    def nullable_type(v, types, instance, schema):
        if instance is None and schema.get("nullable") is True:
            return
        yield from type_check(v, types, instance, schema)

    cls = jsonschema.validators.extend(base, {"type": nullable_type})
    schema = load(name_or_schema) if isinstance(name_or_schema, str) else name_or_schema
    return cls(schema)
