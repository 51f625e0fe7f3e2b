"""The run hash that names a sweep's result files (DIR/runs/<hash>.json, `cosim.app.sweepfile
.run_hash`) depends on every field of a run: each resolved parameter, the seed and the mode.
A field left out would make two runs share a result file (a two-mode sweep collides, a
restarted sweep skips runs it never made). The fields are enumerated from the code's own
definitions (`Params`, `run_hash`'s signature, the `Run` dataclass), so a new field is
covered, or has to be classified here, without editing the checks (issue 22)."""

from __future__ import annotations

import copy
import dataclasses
import inspect
from pathlib import Path
from typing import Any

import pytest

from cosim.app.modes import MODES
from cosim.app.sweepfile import Run, load_sweep, run_hash
from cosim.core.params import Params

BASE_PARAMS: dict[str, Any] = Params().model_dump(mode="json")
BASE = {"params": BASE_PARAMS, "seed": 0, "mode": "kernel"}
# the fields of a Run that are not hashed: the hash itself, and what resolves into the
# params (the same run reached from two sweep files shares one result file)
DERIVED = {"hash", "scenario", "overrides", "grid"}


def _other(value: Any) -> Any:
    """A value of the same kind different from `value`."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value + 0.5
    if isinstance(value, str):
        return value + "-other"
    if isinstance(value, list):
        return value[:-1] if value else [0.0]
    if isinstance(value, dict):
        return {**value, "other": 1}
    if value is None:
        return 1.0
    raise TypeError(f"no other value for {value!r}")


def _hash(**fields: Any) -> str:
    return run_hash(**{**copy.deepcopy(BASE), **fields})


def test_hash_arguments_are_the_runs_fields():
    """run_hash takes every field of a Run except those resolved into the params; a new
    Run field has to be hashed or named in DERIVED."""
    hashed = set(inspect.signature(run_hash).parameters)
    assert hashed == set(BASE)
    run_fields = {f.name for f in dataclasses.fields(Run)}
    assert run_fields == hashed | DERIVED, (
        f"Run fields {sorted(run_fields)}: hashed {sorted(hashed)}, derived {sorted(DERIVED)}"
    )


def test_equal_runs_hash_equal():
    h = _hash()
    assert len(h) == 16 and int(h, 16) >= 0
    assert _hash(params=copy.deepcopy(BASE_PARAMS)) == h
    assert _hash(params=dict(reversed(BASE_PARAMS.items()))) == h  # key order: irrelevant


@pytest.mark.parametrize("key", sorted(BASE_PARAMS))
def test_every_parameter_changes_the_hash(key):
    changed = {**copy.deepcopy(BASE_PARAMS), key: _other(BASE_PARAMS[key])}
    assert _hash(params=changed) != _hash(), f"parameter {key!r} is not in the run hash"


def test_a_parameter_nested_value_changes_the_hash():
    changed = copy.deepcopy(BASE_PARAMS)
    changed["msd_means_m"][0][0] += 1.0
    assert _hash(params=changed) != _hash()


@pytest.mark.parametrize("seed", [1, 2, 1000])
def test_the_seed_changes_the_hash(seed):
    assert _hash(seed=seed) != _hash(), f"seed {seed} hashes as seed 0"


def test_every_mode_hashes_apart():
    hashes = {mode: _hash(mode=mode) for mode in MODES}
    assert len(set(hashes.values())) == len(MODES), f"modes share a run hash: {hashes}"


def test_every_field_changes_the_hash():
    """Each argument of run_hash, changed alone, changes the hash (the params as a whole:
    one key dropped)."""
    h = _hash()
    for name, value in BASE.items():
        other = dict(list(value.items())[:-1]) if name == "params" else _other(value)
        assert _hash(**{name: other}) != h, f"field {name!r} is not in the run hash"


def test_two_mode_sweep_runs_have_their_own_hashes(tmp_path: Path):
    """A sweep over both modes and two seeds: one hash, hence one result file, per run;
    each the hash of its own params, seed and mode."""
    path = tmp_path / "two-modes.toml"
    path.write_text(
        'scenario = "paper"\nmodes = ["kernel", "cosim"]\nseeds = [0, 1]\n'
        "[set]\nM = 200\nduration_s = 1.0\n[grid]\nL = [10, 12]\n",
        encoding="utf-8",
    )
    plan = load_sweep(path)
    assert len(plan.runs) == 2 * 2 * 2
    assert len({r.hash for r in plan.runs}) == len(plan.runs)
    for r in plan.runs:
        assert r.hash == run_hash(r.params, r.seed, r.mode)
