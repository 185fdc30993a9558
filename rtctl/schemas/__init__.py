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
    """A standard jsonschema validator (draft 2020-12, no extension) for a bundled schema name
    or a schema dict. The rtctl schemas need none: a value that is absent or not finite is left
    out of the message (``rtctl.recorder.dumps``), not written as null, so every field has one
    type, which is also all that Foxglove's schema parser accepts."""
    import jsonschema

    schema = load(name_or_schema) if isinstance(name_or_schema, str) else name_or_schema
    return jsonschema.Draft202012Validator(schema)
