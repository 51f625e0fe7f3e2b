"""Python values as TOML value text (for `key=value` overrides), the inverse of reading them."""

from __future__ import annotations

import json
import math
from typing import Any

from cosim.core.errors import ScenarioError


def toml_literal(value: Any) -> str:
    """A TOML value's text (for `key=value` overrides): the inverse of reading it back."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string: same escapes as JSON
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_literal(v)}"
                               for k, v in value.items()) + "}"  # fmt: skip
    raise ScenarioError(f"value {value!r}: no TOML form (type {type(value).__name__})")
