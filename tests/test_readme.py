"""The README against the tool: its scenario table lists exactly what `cosim scenarios`
lists, and every scenario key it names (`--set key=…`, `key = …` in its TOML) is one that
`cosim keys` lists — so neither drifts from the code unnoticed."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _cosim(*args: str) -> str:
    r = subprocess.run([sys.executable, "-m", "cosim", *args], capture_output=True, text=True,
                       timeout=60, check=True)  # fmt: skip
    return r.stdout


def _table_names(text: str) -> set[str]:
    """The names in the README's "Built-in scenarios" table (`a-10/20` expanded)."""
    section = text.split("### Built-in scenarios", 1)[1].split("\n\n", 2)[1]
    names: set[str] = set()
    for cell in re.findall(r"^\| `([^`]+)` \|", section, flags=re.M):
        head, _, tails = cell.rpartition("-")
        if "/" in tails:
            names |= {f"{head}-{t}" for t in tails.split("/")}
        else:
            names.add(cell)
    return names


def test_the_scenario_table_is_what_cosim_scenarios_lists():
    listed = {line.split()[0] for line in _cosim("scenarios").splitlines() if line.strip()}
    assert _table_names(README.read_text()) == listed


def test_every_key_the_readme_sets_is_a_scenario_key():
    keys = {line.split()[0] for line in _cosim("keys").splitlines() if line.strip()}
    text = README.read_text()
    used = set(re.findall(r"--set '?([A-Za-z_][A-Za-z_0-9]*)=", text)) - {"key"}  # key=value
    for block in re.findall(r"```toml\n(.*?)```", text, flags=re.S):  # its scenario files
        used |= set(re.findall(r"^([a-z_][a-z_0-9]*) = ", block, flags=re.M))
    assert len(used) >= 5, f"the README sets few keys: the patterns are wrong ({used})"
    assert used <= keys, sorted(used - keys)
