"""Sweep files (TOML): what to run, validated up front, one `ScenarioError` line per problem.

    scenario = "paper"              # a built-in name or a scenario file (relative to this file)
    modes = ["kernel", "cosim"]     # or mode = "kernel"; without either: "cosim"
    seeds = "0-19"                  # or a list: [0, 1, 5]
    [set]                           # fixed overrides of every run
    duration_s = 10.0
    [grid]                          # the runs are the product of these lists × modes × seeds
    L = [10, 20, 40]
    radio_model = ["bump", "ideal"]

Each run is identified by a hash of its resolved parameters, seed and mode (`run_hash`),
so the same run reached from two sweep files shares one result file.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cosim.app.modes import DEFAULT_MODE, MODES
from cosim.core.errors import ScenarioError
from cosim.core.toml_text import toml_literal
from cosim.scenarios import META_KEYS, load

TOP_KEYS = ("scenario", "description", "mode", "modes", "seeds", "grid", "set")


def run_hash(params: dict[str, Any], seed: int, mode: str) -> str:
    """The id of a run: 16 hex digits of SHA-256 over its resolved parameters, seed, mode."""
    text = json.dumps({"params": params, "seed": seed, "mode": mode}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Run:
    """One run of a sweep: everything a worker needs (picklable) plus its identity."""

    hash: str
    scenario: str
    overrides: tuple[str, ...]
    mode: str
    seed: int
    grid: dict[str, Any]  # this run's value of each grid key
    params: dict[str, Any] = field(repr=False)  # params.model_dump(mode="json")


@dataclass(frozen=True)
class SweepPlan:
    """A validated sweep file: its runs in product order (grid × modes × seeds)."""

    name: str
    source: Path
    scenario: str
    modes: tuple[str, ...]
    seeds: tuple[int, ...]
    grid: dict[str, list[Any]]
    fixed: tuple[str, ...]  # the [set] overrides
    runs: tuple[Run, ...]


def _seeds(value: Any, where: str) -> tuple[int, ...]:
    if isinstance(value, str):
        seeds: list[int] = []
        for part in value.split(","):
            lo, sep, hi = part.strip().partition("-")
            try:
                a, b = int(lo), int(hi) if sep else int(lo)
            except ValueError:
                raise ScenarioError(
                    f"{where}: key 'seeds': value {value!r}: expected '0-19', '1,4,7' or a list"
                ) from None
            if b < a:
                raise ScenarioError(f"{where}: key 'seeds': range {part.strip()!r} is empty")
            seeds += range(a, b + 1)
    elif isinstance(value, list):
        seeds = value
    else:
        raise ScenarioError(f"{where}: key 'seeds': value {value!r}: a list of ints or '0-19'")
    if not seeds:
        raise ScenarioError(f"{where}: key 'seeds': no seeds")
    for s in seeds:
        if not isinstance(s, int) or isinstance(s, bool) or s < 0:
            raise ScenarioError(f"{where}: key 'seeds': value {s!r} must be an int ≥ 0")
    if len(set(seeds)) != len(seeds):
        dup = next(s for s in seeds if seeds.count(s) > 1)
        raise ScenarioError(f"{where}: key 'seeds': seed {dup} is listed twice")
    return tuple(seeds)


def _modes(table: dict[str, Any], where: str) -> tuple[str, ...]:
    if "mode" in table and "modes" in table:
        raise ScenarioError(f"{where}: key 'modes': give either 'mode' or 'modes', not both")
    if "modes" in table:
        modes = table["modes"]
        if not isinstance(modes, list) or not modes:
            raise ScenarioError(f"{where}: key 'modes': value {modes!r} must be a non-empty list")
        key = "modes"
    else:
        modes, key = [table.get("mode", DEFAULT_MODE)], "mode"
    for m in modes:
        if m not in MODES:
            raise ScenarioError(
                f"{where}: key {key!r}: value {m!r} is not a mode ({', '.join(sorted(MODES))})"
            )
    if len(set(modes)) != len(modes):
        raise ScenarioError(f"{where}: key 'modes': a mode is listed twice")
    return tuple(modes)


def _scenario(table: dict[str, Any], base: Path, where: str) -> str:
    spec = table.get("scenario")
    if not isinstance(spec, str) or not spec:
        raise ScenarioError(f"{where}: key 'scenario': missing or not a name/path: {spec!r}")
    candidate = base / spec
    if spec.endswith(".toml") and candidate.is_file():  # a file next to the sweep file
        return str(candidate.resolve())
    return spec


def _table(table: dict[str, Any], key: str, where: str) -> dict[str, Any]:
    value = table.get(key, {})
    if not isinstance(value, dict):
        raise ScenarioError(f"{where}: key {key!r}: must be a table ([{key}])")
    for k in value:
        if k in META_KEYS:
            raise ScenarioError(f"{where}: key '{key}.{k}': a scenario meta key, not a parameter")
    return value


def load_sweep(path: Path | str) -> SweepPlan:
    """Read and validate a sweep file; every grid combination's scenario is loaded here."""
    path = Path(path)
    where = f"sweep {path.name}"
    try:
        table = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{where}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{where}: cannot be read: {exc}") from None
    return plan_from_table(table, path.stem, path, where)


def plan_from_table(table: dict[str, Any], name: str, source: Path, where: str) -> SweepPlan:
    """A sweep plan from a sweep file's table (or the same built in Python: `cosim.run_sweep`);
    a file-relative scenario path is resolved against `source`'s folder."""
    path = source
    for key in table:
        if key not in TOP_KEYS:
            raise ScenarioError(f"{where}: unknown key {key!r} (allowed: {', '.join(TOP_KEYS)})")
    scenario = _scenario(table, path.parent, where)
    modes = _modes(table, where)
    if "seeds" not in table:
        raise ScenarioError(f"{where}: key 'seeds': missing (e.g. seeds = \"0-9\")")
    seeds = _seeds(table["seeds"], where)
    fixed_table = _table(table, "set", where)
    grid = _table(table, "grid", where)
    for k, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ScenarioError(f"{where}: key 'grid.{k}': value {values!r}: a non-empty list")
        if k in fixed_table:
            raise ScenarioError(f"{where}: key 'grid.{k}': also fixed in [set]")
    fixed = tuple(f"{k}={toml_literal(v)}" for k, v in fixed_table.items())
    try:
        load(scenario, fixed)
    except ScenarioError as exc:
        raise ScenarioError(f"{where}: [set]: {exc}") from None
    runs: list[Run] = []
    seen: set[str] = set()
    keys = list(grid)
    for combo in itertools.product(*(grid[k] for k in keys)):
        values = dict(zip(keys, combo, strict=True))
        overrides = fixed + tuple(f"{k}={toml_literal(v)}" for k, v in values.items())
        try:
            params = load(scenario, overrides).params.model_dump(mode="json")
        except ScenarioError as exc:
            shown = ", ".join(f"{k} = {toml_literal(v)}" for k, v in values.items())
            raise ScenarioError(f"{where}: grid {shown}: {exc}") from None
        for mode in modes:
            for seed in seeds:
                h = run_hash(params, seed, mode)
                if h in seen:
                    raise ScenarioError(f"{where}: key 'grid': two grid values give the same run")
                seen.add(h)
                runs.append(Run(h, scenario, overrides, mode, seed, values, params))
    return SweepPlan(name, path, scenario, modes, seeds, grid, fixed, tuple(runs))
