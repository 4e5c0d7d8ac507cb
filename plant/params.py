"""Parameter files: TOML with SI units in the names and a source beside each value."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

PARAM_DIR = Path(__file__).resolve().parent / "params"


class ParameterError(Exception):
    """A parameter file is missing or malformed."""


#: Parameters that may be negative (everything else is a magnitude: finite and >= 0).
SIGNED = frozenset({"gearbox.ratios.R"})  # reverse turns the output backwards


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
    """Against the shipped file of the same clutch model: the same keys and kinds, and every number finite and
    >= 0 unless it is in SIGNED. Raises ParameterError naming the file, the key, the value and the rule."""
    model = params.get("clutch_model")
    if model not in ("detailed", "ideal"):
        raise ParameterError(f"{path}: clutch_model must be 'detailed' or 'ideal', not {model!r}")
    ref_path = PARAM_DIR / f"{model}.toml"
    ref, got = _flatten(_read(ref_path)), _flatten(params)
    problems = [f"missing parameter {k} (see {ref_path})" for k in ref if k not in got]
    problems += [f"unknown parameter {k} (a typo? the keys are those of {ref_path})" for k in got if k not in ref]
    for key, value in got.items():
        if key not in ref:
            continue
        if _kind(value) != _kind(ref[key]):
            problems.append(f"{key} = {value!r} must be a {_kind(ref[key])}")
        elif _kind(value) == "number" and not (math.isfinite(value) and (value >= 0 or key in SIGNED)):
            problems.append(f"{key} = {value!r} is out of range (must be finite and >= 0)")
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise ParameterError(f"{path}: {problems[0]}{more}")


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
