"""`cosim repair`: make the outputs of a run that was killed outright whole again.

A run killed with SIGKILL (or by the kernel's OOM killer) cannot close anything: its
`.rrd` lacks the footer rerun writes at close (`rerun rrd verify` fails, the SDK's
`RrdReader.store()` refuses it), and its summary.json still says "running". The chunks
before the cut are intact, and rerun's own `rerun rrd optimize IN -o OUT` rewrites them
into a file with a footer (checked with rerun-sdk 0.41). Repair does that into a
temporary file beside the original, checks the result (`rerun rrd verify`, then the SDK
opens it), keeps the original as `NAME.rrd.cut` and moves the result into place
atomically. A recording that verifies is left alone. The summary is marked "killed"
(with how far metrics.csv got) only if its process is gone.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from cosim.core.types import Sample
from cosim.observe.output import read_metrics, write_summary

RRD_MAGIC = b"RRF"  # every .rrd starts with RRF0, RRF1 or RRF2 (the stream header)
RERUN_TIMEOUT_S = 600.0


class RepairError(ValueError):
    """A path that cannot be repaired; the message is one line for the user."""


def repair(path: Path) -> list[str]:
    """Repair a run directory (its recording and summary) or one .rrd; one line per finding."""
    if not path.exists():
        raise RepairError(f"repair: {path}: no such file or directory")
    if path.is_dir():
        return _repair_run_dir(path)
    if not _is_rrd(path):
        raise RepairError(f"repair: {path}: not a run directory or a rerun recording (.rrd)")
    return [repair_rrd(path)]


def _repair_run_dir(run_dir: Path) -> list[str]:
    """Every recording of the run, then its summary (refused while the run still goes)."""
    summary_path = run_dir / "summary.json"
    if not summary_path.is_file() and not (run_dir / "metrics.csv").is_file():
        raise RepairError(
            f"repair: {run_dir}: not a run directory (no summary.json, no metrics.csv)"
        )
    summary = _read_summary(summary_path) if summary_path.is_file() else {}
    pid = _live_pid(summary) if summary.get("status") == "running" else None
    if pid is not None:
        raise RepairError(f"repair: {run_dir}: the run is still going (pid {pid}); nothing changed")
    rrds = _recordings(run_dir, summary)
    lines = [repair_rrd(p) for p in rrds] or [f"{run_dir}: no .rrd recording to repair"]
    lines.append(_mark_killed(summary_path, summary, run_dir / "metrics.csv"))
    return lines


def _read_summary(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise RepairError(f"repair: {path}: cannot be read as JSON: {exc}") from None
    if not isinstance(data, dict):
        raise RepairError(f"repair: {path}: not a run summary (a JSON object)")
    return data


def _recordings(run_dir: Path, summary: dict[str, Any]) -> list[Path]:
    """The run's .rrd: the path its summary names (as given, else beside the summary),
    and any .rrd inside the directory."""
    found: list[Path] = []
    entry = summary.get("rrd")
    named = entry.get("path") if isinstance(entry, dict) else None
    if named:
        for candidate in (Path(named), run_dir / Path(named).name):
            if candidate.is_file():
                found.append(candidate)
                break
    found += sorted(p for p in run_dir.glob("*.rrd") if not p.name.startswith("."))
    unique: dict[Path, Path] = {}
    for p in found:
        unique.setdefault(p.resolve(), p)
    return list(unique.values())


def _is_rrd(path: Path) -> bool:
    try:
        with path.open("rb") as fh:
            return fh.read(len(RRD_MAGIC)) == RRD_MAGIC
    except OSError:
        return False


# ---------------------------------------------------------------- the recording


def rerun_executable() -> str:
    """The `rerun` binary the rerun-sdk wheel ships (rerun_cli), else one on PATH."""
    try:
        import rerun_cli

        binary = Path(rerun_cli.__file__).parent / "rerun"
        if binary.is_file():
            return str(binary)
    except ImportError:
        pass
    found = shutil.which("rerun")
    if found is None:
        raise RepairError("repair: the `rerun` executable (it comes with rerun-sdk) is missing")
    return found


def _rerun(*args: str) -> subprocess.CompletedProcess:
    """`rerun ARGS…`, output captured, its logging quiet."""
    env = {**os.environ, "RUST_LOG": "error"}
    try:
        return subprocess.run(
            [rerun_executable(), *args], capture_output=True, text=True,
            timeout=RERUN_TIMEOUT_S, env=env, check=False,
        )  # fmt: skip
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise RepairError(f"repair: `rerun {' '.join(args)}` could not run: {exc}") from None


def verify(path: Path) -> tuple[bool, str]:
    """(`rerun rrd verify` passes, its last line of output)."""
    done = _rerun("rrd", "verify", str(path))
    text = (done.stderr.strip() or done.stdout.strip()).splitlines()
    return done.returncode == 0, text[-1] if text else ""


def recordings_in(path: Path) -> int:
    """How many recordings the SDK finds in a footed .rrd (it raises on a footerless one)."""
    import rerun as rr  # only when repairing

    reader = rr.chunk.RrdReader(str(path))
    reader.store()  # the check that a cut file fails: "Legacy RRD without footer"
    return len(reader.recordings())


def repair_rrd(path: Path) -> str:
    """Rewrite a footerless .rrd into one that verifies, keeping the original as .cut."""
    if path.stat().st_size == 0 or not _is_rrd(path):
        raise RepairError(f"repair: {path}: not a rerun recording (.rrd), or nothing in it")
    ok, _ = verify(path)
    if ok:
        return f"{path}: fine (rerun rrd verify passes); nothing changed"
    tmp = path.with_name(f".{path.name}.repairing.rrd")
    try:
        _rewrite(path, tmp)
        keep = _free_name(path.with_name(path.name + ".cut"))
        try:
            os.link(path, keep)  # the original stays reachable under its new name
        except OSError:
            shutil.copy2(path, keep)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return (
        f"{path}: had no footer (cut short); rewritten with rerun rrd optimize and verified; "
        f"the original is kept as {keep.name}"
    )


def _rewrite(path: Path, tmp: Path) -> None:
    """`rerun rrd optimize path -o tmp`, then check tmp: it verifies and the SDK opens it."""
    done = _rerun("rrd", "optimize", str(path), "-o", str(tmp))
    if done.returncode != 0:
        last = (done.stderr.strip() or done.stdout.strip()).splitlines()[-1:] or ["?"]
        raise RepairError(f"repair: {path}: rerun rrd optimize failed: {last[0]}")
    ok, why = verify(tmp)
    try:
        count = recordings_in(tmp) if ok else 0
    except (RuntimeError, ValueError) as exc:
        ok, why = False, str(exc).splitlines()[0]
        count = 0
    if not ok or count == 0:
        raise RepairError(f"repair: {path}: nothing recoverable ({why or 'no recording in it'})")


def _free_name(path: Path) -> Path:
    """path, or path-2, path-3, … whichever does not exist yet."""
    candidate, n = path, 1
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.name}-{n}")
    return candidate


# ---------------------------------------------------------------- the summary


def _live_pid(summary: dict[str, Any]) -> int | None:
    """The pid of the process that wrote a "running" summary if it still runs here."""
    pid, host = summary.get("pid"), summary.get("host")
    if not isinstance(pid, int) or host != socket.gethostname() or pid == os.getpid():
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        return pid  # someone else's process: alive
    stat = Path(f"/proc/{pid}/stat")
    try:  # a zombie (killed, not yet reaped) is gone; so is an unrelated reused pid
        if stat.read_text().rsplit(")", 1)[1].split()[0] in "ZX":
            return None
        if b"cosim" not in Path(f"/proc/{pid}/cmdline").read_bytes():
            return None
    except (OSError, IndexError):
        pass
    return pid


def _mark_killed(summary_path: Path, summary: dict[str, Any], csv: Path) -> str:
    """A "running" summary becomes "killed", with how far metrics.csv got."""
    status = summary.get("status")
    if not summary:
        return f"{summary_path}: missing; nothing to mark"
    if status != "running":
        return f"{summary_path}: status {status!r}; unchanged"
    rows = read_metrics(csv) if csv.is_file() else {}
    t = rows.get("t_s")
    reached = float(t[-1]) if t is not None and len(t) else None
    final = {name: _cell(name, rows[name][-1]) for name in Sample.columns() if name in rows}
    rest = {k: v for k, v in summary.items() if k != "status"}
    rest.update(
        interrupted=True,
        interruption="killed (the process ended without closing its outputs)",
        sampled_until_s=reached,
        final=final if reached is not None else {},
        repaired_at=datetime.now(UTC).isoformat(timespec="seconds"),
    )
    write_summary(summary_path, {"status": "killed", **rest})
    where = f"metrics.csv reaches t = {reached:g} s" if reached is not None else "no samples"
    return f"{summary_path}: status running → killed ({where})"


def _cell(name: str, value: float) -> float | int | None:
    """A metrics.csv cell as the summary's final metrics hold it (ints stay ints)."""
    if value != value:  # NaN: an empty cell
        return None
    return int(value) if Sample.__dataclass_fields__[name].type == "int" else float(value)
