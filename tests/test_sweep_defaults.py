"""Issue 22, items 2 and 9: one default mode (the co-simulation) for every entry point,
said in the first line of every sweep; help text for every option of every command; and
the memory and time estimate of `cosim run` applied to sweeps and reproductions (per run
× workers), refused or announced the same way."""

from __future__ import annotations

import argparse
import inspect
import json
import logging

import pytest

import cosim
from cosim.app import resources
from cosim.app.cli import build_parser
from cosim.app.cli import main as cli_main
from cosim.app.resources import estimate_resources
from cosim.core.errors import ScenarioError
from cosim.scenarios import load

TINY = ("duration_s=1.0", "M=300", "L=5")
HUGE_M = 10**12  # ~240 TB of MSDs: more than any machine has


def _sweep_parser() -> argparse.ArgumentParser:
    from cosim.app import sweep

    return sweep.build_parser()


def _parsers(parser: argparse.ArgumentParser, name: str):
    """(name, parser) of this parser and every subcommand's, depth first."""
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                yield from _parsers(sub, f"{name} {sub_name}")


def _file(tmp_path, text: str):
    path = tmp_path / "s.toml"
    path.write_text(text, encoding="utf-8")
    return path


TINY_FILE = 'scenario = "paper"\nseeds = "0-1"\n[set]\nduration_s = 1.0\nM = 300\nL = 5\n'


# ---------------------------------------------------------------- help


@pytest.mark.parametrize("which", ["cosim", "python -m cosim.sweep"])
def test_every_option_of_every_command_has_help(which):
    """Walk the parsers: every option and positional of every (sub)command has a help
    text (argparse.SUPPRESS, a deliberately hidden flag, counts), and so has every
    subcommand in `cosim --help`."""
    root = build_parser() if which == "cosim" else _sweep_parser()
    missing = []
    for name, parser in _parsers(root, which):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                listed = {a.dest for a in action._choices_actions if a.help}
                missing += [f"{name} {c} (subcommand)" for c in action.choices if c not in listed]
                continue
            if not action.help:
                missing.append(f"{name} {'/'.join(action.option_strings) or action.dest}")
    assert missing == []


# ---------------------------------------------------------------- default mode


def test_every_entry_point_defaults_to_the_cosimulation(tmp_path):
    """cosim run, python -m cosim.sweep, sweep(), a sweep file without mode, the library's
    run and run_sweep: all "cosim"."""
    from cosim.app.sweep import sweep
    from cosim.app.sweepfile import plan_from_table

    run_args = build_parser().parse_args(["run", "paper"])
    assert run_args.mode == "cosim"
    assert _sweep_parser().parse_args(["paper"]).mode == "cosim"
    assert inspect.signature(sweep).parameters["mode"].default == "cosim"
    plan = plan_from_table({"scenario": "paper", "seeds": [0]}, "t", tmp_path / "t.toml", "t")
    assert plan.modes == ("cosim",) and {r.mode for r in plan.runs} == {"cosim"}
    assert inspect.signature(cosim.run).parameters["mode"].default == "cosim"
    assert tuple(inspect.signature(cosim.run_sweep).parameters["modes"].default) == ("cosim",)


def test_module_sweep_runs_cosim_and_says_so_first(capsys):
    """`python -m cosim.sweep paper --seeds 0-1` (no --mode) co-simulates (radio_pdr is a
    co-simulation counter) and its first line names mode, seeds, runs and workers."""
    from cosim.app.sweep import main

    args = ["paper", "--seeds", "0-1", *[a for kv in TINY for a in ("--set", kv)]]
    assert main(args) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "paper: mode cosim, seeds 0-1, 2 runs, 2 workers"
    assert all("radio_pdr=" in line for line in lines[1:3])


def test_module_sweep_json_keeps_stdout_json(capsys):
    """With --json the first line goes to stderr and stdout is the JSON alone."""
    from cosim.app.sweep import main

    args = ["paper", "--seeds", "3", "--mode", "kernel", "--workers", "1", "--json",
            *[a for kv in TINY for a in ("--set", kv)]]  # fmt: skip
    assert main(args) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out)["mode"] == "kernel"
    assert cap.err.splitlines()[0] == "paper: mode kernel, seeds 3, 1 run, 1 worker"


def test_sweep_file_first_line_names_mode_seeds_runs_workers(tmp_path, capsys):
    """`cosim sweep FILE` (no mode in the file): the first line of its output says
    mode cosim, the seeds, the runs and the workers, before the summary."""
    code = cli_main(["sweep", str(_file(tmp_path, TINY_FILE)), "--out", str(tmp_path / "o")])
    assert code == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "s: mode cosim, seeds 0-1, 2 runs, 2 workers"
    import pyarrow.parquet as pq

    assert pq.read_table(tmp_path / "o" / "runs.parquet")["mode"].to_pylist() == ["cosim"] * 2


# ---------------------------------------------------------------- resources


def _one_line_refusal(err: str, what: str) -> None:
    assert err.count("\n") == 1 and err.startswith("cosim")
    assert f"the {what} needs about" in err and "pass --force to run anyway" in err


def test_cosim_sweep_refuses_a_sweep_too_big_like_cosim_run(tmp_path, capsys):
    """A sweep file whose runs need 240 TB each: exit 2 and one line on stderr, as
    `cosim run` refuses the same scenario; nothing is written, nothing on stdout."""
    text = f'scenario = "paper"\nseeds = "0-1"\n[set]\nM = {HUGE_M}\n'
    out = tmp_path / "o"
    assert cli_main(["run", "paper", "--set", f"M={HUGE_M}", "--out", str(out)]) == 2
    run_err = capsys.readouterr().err
    assert cli_main(["sweep", str(_file(tmp_path, text)), "--out", str(out)]) == 2
    cap = capsys.readouterr()
    _one_line_refusal(cap.err, "sweep")
    assert cap.err.split(":")[:3] == run_err.split(":")[:3]  # "cosim: error: M=1e12"
    assert "2 workers ×" in cap.err and "--workers" in cap.err
    assert cap.out == "" and not out.exists()


def test_module_sweep_refuses_the_same_way(capsys):
    from cosim.app.sweep import main

    assert main(["paper", "--seeds", "0-3", "--set", f"M={HUGE_M}"]) == 2
    cap = capsys.readouterr()
    _one_line_refusal(cap.err, "sweep")
    assert cap.out == ""


def test_reproduce_refuses_before_anything_runs(tmp_path, capsys, monkeypatch):
    """`cosim reproduce --quick` with 1 MB available: exit 2, one line, no output dir."""
    monkeypatch.setattr(resources, "available_memory", lambda: (1e6, "test"))
    out = tmp_path / "rep"
    assert cli_main(["reproduce", "--quick", "--out", str(out)]) == 2
    cap = capsys.readouterr()
    _one_line_refusal(cap.err, "reproduction")
    assert cap.out == "" and not out.exists()


def test_memory_is_per_run_times_workers(monkeypatch, caplog):
    """With room for 1.5 runs: one worker (or two runs on four workers … of one run) fits,
    two workers are refused, --force runs them with a warning."""
    params = load("paper", list(TINY)).params
    per_run = estimate_resources(params, "cosim").memory_bytes
    monkeypatch.setattr(resources, "available_memory", lambda: (1.5 * per_run, "test"))
    resources.check_sweep_resources([(params, "cosim", 4)], 1)
    resources.check_sweep_resources([(params, "cosim", 1)], 4)  # one run: one worker busy
    with pytest.raises(ScenarioError, match="2 workers"):
        resources.check_sweep_resources([(params, "cosim", 4)], 2)
    with caplog.at_level(logging.WARNING, logger="cosim.app.resources"):
        resources.check_sweep_resources([(params, "cosim", 4)], 2, force=True)
    assert any(r.getMessage().startswith("--force: ") for r in caplog.records)


def test_long_sweep_is_announced_with_its_estimate(caplog):
    """Many runs' computation over the workers above a minute: one warning, as cosim run."""
    params = load("paper").params
    one = estimate_resources(params, "cosim").work_s
    n = int(2 * 61 / one) + 2
    with caplog.at_level(logging.WARNING, logger="cosim.app.resources"):
        resources.check_sweep_resources([(params, "cosim", n)], 2)
    texts = [r.getMessage() for r in caplog.records]
    assert len(texts) == 1 and texts[0].startswith("this sweep needs about")
    assert f"{n} runs on 2 workers" in texts[0]


def test_run_sweep_checks_only_the_runs_to_do(tmp_path, monkeypatch):
    """`run_sweep` (the library's and reproduce's sweeps) refuses too, but a finished
    sweep, with nothing to do, is not refused; `check=False` skips the check."""
    from cosim.app.sweep import run_sweep
    from cosim.app.sweepfile import load_sweep

    plan = load_sweep(_file(tmp_path, TINY_FILE.replace('"0-1"', "[0]")))
    monkeypatch.setattr(resources, "available_memory", lambda: (1e6, "test"))
    with pytest.raises(ScenarioError, match="the sweep needs about"):
        run_sweep(plan, tmp_path / "o", workers=1)
    rep = run_sweep(plan, tmp_path / "o", workers=1, check=False)
    assert rep["ran"] == 1
    assert run_sweep(plan, tmp_path / "o", workers=1)["skipped"] == 1
