"""Scenario files (TOML) and their loading and validation, in one place.

A scenario is a flat table of `cosim.params.Params` keys plus three meta keys:
`description`, `extends` (a built-in name or a path it inherits from) and `seed`
(the default seed). Overrides come as `key=value` texts (the CLI's `--set`, read as
TOML) or as Python values (`cosim.scenario("paper", L=40)`); both are validated the
same way. Every problem becomes one `ScenarioError` line naming where the bad value
came from (the file, the `--set`, the call), the key, the value and what is allowed.
"""

from __future__ import annotations

import difflib
import json
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from dataclasses import field as dc_field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

from pydantic import BaseModel, ValidationError

from cosim.core.errors import ScenarioError
from cosim.core.params import RULES, Params

BUILTIN_DIR = Path(__file__).resolve().parent
META_KEYS = ("description", "extends", "seed")
__all__ = ["Scenario", "ScenarioError", "builtin_names", "describe_keys", "load"]


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: its name, description, parameters and default seed."""

    name: str
    description: str
    params: Params
    seed: int | None = None
    source: str = ""
    #: the overrides applied on top of the file, in order: (key, Python value)
    overrides: tuple[tuple[str, Any], ...] = dc_field(default=(), compare=False)

    def override_texts(self) -> tuple[str, ...]:
        """The overrides as `key=value` texts (TOML values), as `--set` takes them."""
        from cosim.core.toml_text import toml_literal

        return tuple(f"{k}={toml_literal(v)}" for k, v in self.overrides)


def builtin_names() -> list[str]:
    """Names of the scenarios shipped with the package, sorted."""
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.toml"))


def _resolve(spec: str, base: Path | None = None) -> Path:
    """A path for a scenario given as a file path or a built-in name."""
    candidate = Path(spec)
    if base is not None and not candidate.is_absolute():
        candidate = base / candidate
    if candidate.suffix == ".toml" and candidate.is_file():
        return candidate
    builtin = BUILTIN_DIR / f"{spec}.toml"
    if builtin.is_file():
        return builtin
    if candidate.is_file():
        return candidate
    names = builtin_names()
    near = difflib.get_close_matches(Path(spec).stem if spec.endswith(".toml") else spec, names)
    if near:
        hint = "did you mean " + " or ".join(repr(n) for n in near) + "?"
    else:
        hint = f"built-in: {', '.join(names)}"
    raise ScenarioError(f"scenario {spec!r}: no such file or built-in scenario ({hint})")


def _read_table(path: Path) -> dict[str, Any]:
    """Parse one TOML file; syntax errors become one line naming the file."""
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario {path.name}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"scenario {path.name}: cannot be read: {exc}") from None


def _merged_table(
    path: Path, seen: tuple[Path, ...] = (), files: dict[str, str] | None = None
) -> dict[str, Any]:
    """The file's table on top of everything it `extends` (child keys win); `files`
    gets, for each key, the file that set it (`scenario NAME.toml`, for errors)."""
    if path.resolve() in seen:
        raise ScenarioError(f"scenario {path.name}: key 'extends' forms a cycle")
    table = _read_table(path)
    parent = table.pop("extends", None)
    here = {key: f"scenario {path.name}" for key in table}
    if parent is not None:
        if not isinstance(parent, str):
            raise ScenarioError(
                f"scenario {path.name}: key 'extends': value {parent!r} must be a name"
            )
        try:
            parent_path = _resolve(parent, path.parent)
        except ScenarioError as exc:
            raise ScenarioError(f"scenario {path.name}: key 'extends': {exc}") from None
        inherited: dict[str, str] = {}
        base = _merged_table(parent_path, (*seen, path.resolve()), inherited)
        base.pop("description", None)
        table, here = {**base, **table}, {**inherited, **here}
    if files is not None:
        files.update(here)
    return table


def parse_override(text: str) -> tuple[str, Any]:
    """`key=value` from the command line; the value is read as TOML, and only as TOML:
    an unquoted word is refused (a string needs its quotes, as in a scenario file), so
    no value changes type with its spelling (`ideal` vs `inf` vs `true`)."""
    key, sep, raw = text.partition("=")
    key, raw = key.strip(), raw.strip()
    if not sep or not key:
        raise ScenarioError(f"--set {text!r}: expected key=value")
    try:
        return key, tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        pass
    where = f"--set {key}={raw}"
    _check_override(key, where)
    field = Params.model_fields.get(key)
    if field is None:
        raise ScenarioError(f"{where}: unknown key {key!r} (`cosim keys` lists them)")
    if get_origin(field.annotation) is Literal:
        quoted = json.dumps(raw.strip("'\""))
        raise ScenarioError(f"{where}: a string needs quotes: --set '{key}={quoted}'")
    raise ScenarioError(
        f"{where}: key {key!r}: value {raw!r} is not a TOML value; allowed: {key_limits(key)}"
    )


def _describe_error(
    exc: ValidationError, table: dict[str, Any], where: str, sources: Mapping[str, str]
) -> str:
    """First validation error as one line: where the value came from, key, value and what
    is allowed (`sources`: key → the file or override that set it)."""
    err = exc.errors()[0]
    loc = ".".join(str(x) for x in err["loc"])
    where = sources.get(str(err["loc"][0]) if err["loc"] else "", where)
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        return f"{where}: unknown key {loc!r} (`cosim keys` lists them)"
    if msg.startswith("key '"):  # a cross-field check that already names its key
        inner, _, rest = msg[len("key '") :].partition("'")
        if not loc:  # a check across keys: blame the key it names, else one it compares with
            others = [k for k in sources if re.search(rf"\b{re.escape(k)}\b", rest)]
            named = [inner.split(".")[0], *others]
            blamed = [k for k in named if k in sources]
            overridden = [k for k in blamed if not sources[k].startswith("scenario ")]
            where = sources[(overridden or blamed)[0]] if blamed else where
        return f"{where}: key {'.'.join(filter(None, (loc, inner)))!r}{rest}"
    if not loc:
        return f"{where}: {msg}"
    value = err.get("input", table.get(loc))
    return f"{where}: key {loc!r}: value {value!r} is not allowed: {msg}"


def _validate(table: dict[str, Any], where: str, sources: Mapping[str, str]) -> Params:
    try:
        return Params(**table)
    except ValidationError as exc:
        raise ScenarioError(_describe_error(exc, table, where, sources)) from None


def load(
    spec: str | Path,
    overrides: Sequence[str] = (),
    values: Mapping[str, Any] | None = None,
    caller: str = "",
) -> Scenario:
    """Load, merge, override and validate a scenario given by path or built-in name.

    `overrides`: `key=value` texts (`--set`, TOML values); `values`: Python values, applied
    after them; `caller` names where `values` came from in errors (default: a call of
    `cosim.scenario`)."""
    path = _resolve(str(spec))
    files: dict[str, str] = {}
    table = _merged_table(path, files=files)
    sources: dict[str, str] = dict(files)  # key → where its value came from
    applied: list[tuple[str, Any]] = []
    for text in overrides:
        key, value = parse_override(text)
        _check_override(key, f"--set {key}")
        table[key], sources[key] = value, f"--set {text.strip()}"
        applied.append((key, value))
    for key, value in (values or {}).items():
        where = caller or f"cosim.scenario({path.stem!r}, {key}={value!r})"
        _check_override(key, where)
        table[key], sources[key] = value, where
        applied.append((key, value))
    description = str(table.pop("description", ""))
    seed = table.pop("seed", None)
    if seed is not None and (not isinstance(seed, int) or isinstance(seed, bool) or seed < 0):
        where = sources.get("seed", f"scenario {path.name}")
        raise ScenarioError(f"{where}: key 'seed': value {seed!r} must be an int ≥ 0")
    params = _validate(table, f"scenario {path.name}", sources)
    return Scenario(path.stem, description, params, seed, str(path), tuple(applied))


def _check_override(key: str, where: str) -> None:
    """An override names a parameter, not a meta key."""
    if key in META_KEYS:
        raise ScenarioError(f"{where}: '{key}' is a scenario meta key, not a parameter")


def describe_keys() -> list[str]:
    """One line per parameter key: name, default, help text and what is allowed (`cosim keys`)."""
    lines = []
    for name, field in Params.model_fields.items():
        text = f"{name:20s} default {field.default!r:14}  {field.description or ''}"
        lines.append(f"{text}; allowed: {key_limits(name)}")
    return lines


BOUNDS = (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤"))  # pydantic's Field(gt=…) metadata


def key_limits(name: str, model: type[BaseModel] = Params) -> str:
    """What a key accepts, e.g. "finite, > 0" or "integer, ≥ 1" (with cross-key rules);
    for a list of events, what each event's keys accept."""
    field = model.model_fields[name]
    annotation = field.annotation
    args = get_args(annotation)
    parts = []
    if get_origin(annotation) is Literal:
        parts.append("one of " + ", ".join(repr(v) for v in args))
    elif annotation is bool:
        parts.append("true or false")
    elif annotation is int:
        parts.append("integer")
    elif args and isinstance(args[0], type) and issubclass(args[0], BaseModel):
        event = args[0]
        inner = "; ".join(f"{k}: {key_limits(k, event)}" for k in event.model_fields)
        parts.append(f"each {{{inner}}}")
    elif "float" in str(annotation) and not any(
        getattr(m, "allow_inf_nan", False) for m in field.metadata
    ):
        parts.append("finite")
    for attr, sign in BOUNDS:
        parts += [f"{sign} {getattr(m, attr):g}" for m in field.metadata if hasattr(m, attr)]
    if model is Params and name in RULES:
        parts.append(RULES[name])
    if type(None) in args:
        parts.append("or unset")
    return ", ".join(parts) or "any"
