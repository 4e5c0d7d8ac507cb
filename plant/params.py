"""Parameter files: TOML with SI units in the names and a source beside each value, checked against the schema."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from .param_schema import problems

PARAM_DIR = Path(__file__).resolve().parent / "params"


class ParameterError(Exception):
    """A parameter file is missing or malformed."""


def _read(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ParameterError(f"parameter file not found: {path}")
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: {exc}") from None


def _resolve(name_or_path: str | Path, relative_to: Path | None = None) -> Path:
    path = Path(name_or_path)
    if not path.suffix:
        return PARAM_DIR / f"{name_or_path}.toml"
    if relative_to is not None and not path.is_absolute():
        return relative_to.parent / path
    return path


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in d.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, (int, float)):
        return "number"
    return type(value).__name__


def apply_set(params: dict[str, Any], assignment: str, source: str = "--set") -> None:
    """`section.key=value` (value in TOML syntax) into params, in place; the key must exist."""
    key, sep, text = assignment.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ParameterError(f"{source}: '{assignment}' is not section.key=value")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        raise ParameterError(f"{source}: '{text.strip()}' is not a TOML value (in {assignment})") from None
    *sections, leaf = key.split(".")
    node: Any = params
    for name in sections:
        node = node.get(name) if isinstance(node, dict) else None
    if not isinstance(node, dict) or leaf not in node:
        raise ParameterError(f"{source}: unknown parameter {key}")
    if _kind(node[leaf]) != _kind(value):
        raise ParameterError(f"{source}: {key} needs a {_kind(node[leaf])}, not {text.strip()}")
    node[leaf] = value


def validate(params: dict[str, Any], path: Path) -> None:
    """Against the schema (plant/param_schema.py): every key present and known, of its kind, within its
    physical range, and the relations between keys. Raises ParameterError naming the file, the key, the value
    and the allowed range."""
    model = params.get("clutch_model")
    if model not in ("detailed", "ideal"):
        raise ParameterError(f"{path}: clutch_model must be 'detailed' or 'ideal', not {model!r}")
    found = problems(_flatten(params))
    if found:
        more = f" (and {len(found) - 1} more)" if len(found) > 1 else ""
        raise ParameterError(f"{path}: {found[0]}{more}")


def load_params(name_or_path: str | Path = "detailed", sets: tuple[str, ...] = ()) -> dict[str, Any]:
    """Load `plant/params/<name>.toml` or a TOML file, validated.

    A file with `base = "detailed"` (a name or a path relative to it) holds only what differs from its base;
    `sets` are `section.key=value` changes on top (`--set` on the command line).
    """
    path = _resolve(name_or_path)
    params = _read(path)
    base = params.pop("base", None)
    if base is not None:
        base_path = _resolve(str(base), path)
        if base_path.resolve() == path.resolve():
            raise ParameterError(f"{path}: base names the file itself")
        params = _merge(load_params(base_path), params)
    for item in sets:
        apply_set(params, item)
    validate(params, Path(f"{path} with --set {' '.join(sets)}") if sets else path)
    return params
