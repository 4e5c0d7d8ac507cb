"""Parameter files: TOML with SI units in the names and a source beside each value."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

PARAM_DIR = Path(__file__).resolve().parent / "params"


class ParameterError(Exception):
    """A parameter file is missing or malformed."""


def load_params(name_or_path: str | Path = "detailed") -> dict[str, Any]:
    """Load `plant/params/<name>.toml` or a path to a TOML file."""
    path = Path(name_or_path)
    if not path.suffix:
        path = PARAM_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        raise ParameterError(f"parameter file not found: {path}")
    try:
        with open(path, "rb") as f:
            params = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: {exc}") from None
    if params.get("clutch_model") not in ("detailed", "ideal"):
        raise ParameterError(f"{path}: clutch_model must be 'detailed' or 'ideal'")
    return params
