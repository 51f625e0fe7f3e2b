"""A curated mutation check: would the test suite notice a wrong result?

    .venv/bin/python scripts/mutants.py              # every mutant, both cores
    .venv/bin/python scripts/mutants.py --check      # only check that every patch applies
    .venv/bin/python scripts/mutants.py --only law-load-gain crc-extra --jobs 1

Each mutant is a one-line semantic bug written as a source patch (a text that must
occur exactly once in its file, and what replaces it). For each mutant the tree is
copied (sources, tests, numba's warm cache) to a temporary directory, the patch is
applied, numba's cache of the patched module and of every module importing it
(transitively) is dropped — a compiled caller embeds its compiled callees — and the
test files that cover the subject run there against the copy. A mutant is killed when
they fail. It prints one row per mutant (killed or survived, by which tests, seconds)
and exits 1 if any mutant survived or any patch no longer applies (after a refactor:
an error naming the mutant, never a silent pass). Not part of CI (about 10–20 min on
two cores); run it after changing tests or the code they cover.
"""

from __future__ import annotations

import argparse
import ast
import logging
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("cosim", "vehicles", "radio", "scenarios")
COPIED = (*PACKAGES, "tests", "examples", "pyproject.toml")
TIMEOUT_S = 600
log = logging.getLogger("mutants")


@dataclass(frozen=True)
class Mutant:
    """A one-line bug: in `path`, `old` (occurring exactly once) becomes `new`."""

    name: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]


def m(name: str, path: str, old: str, new: str, *tests: str) -> Mutant:
    return Mutant(name, path, old, new, tuple(f"tests/{t}.py" for t in tests))


LAW = "cosim/swarm/law.py"
MUTANTS: tuple[Mutant, ...] = (
    # --- the control law (method.md §1, §2, §5)
    m("law-sigma-eps", LAW, "    z_sigma = (root - 1.0) / law.eps",
      "    z_sigma = (root - 1.0) / (2.0 * law.eps)", "test_flocking", "test_compiled_swarm"),
    m("law-gradient-sign", LAW, "    g = gradient / root", "    g = -gradient / root",
      "test_flocking", "test_compiled_swarm"),
    m("law-consensus-sign", LAW, "    return g * dx + a_ij * dpx, g * dy + a_ij * dpy",
      "    return g * dx - a_ij * dpx, g * dy - a_ij * dpy", "test_flocking",
      "test_compiled_swarm"),
    m("law-repulsive-clip", LAW, "    return min(psi, 0.0) if law.repulsive else psi",
      "    return max(psi, 0.0) if law.repulsive else psi", "test_flocking",
      "test_compiled_swarm"),
    m("law-load-gain", LAW, "    return law.a * (1.0 - bump_of(",
      "    return law.b * (1.0 - bump_of(", "test_flocking", "test_compiled_swarm"),
    m("law-load-threshold", LAW, "    loaded = nu_j > law.n_max and sq <= law.r2",
      "    loaded = nu_j >= law.n_max - 1 and sq <= law.r2", "test_flocking",
      "test_compiled_swarm"),
    m("law-load-beyond-r", LAW, "    loaded = nu_j > law.n_max and sq <= law.r2",
      "    loaded = nu_j > law.n_max", "test_flocking", "test_compiled_swarm"),
    m("bump-plateau", LAW, "    t = (z - z1) / (z0 - z1)", "    t = z / (z0 - z1)",
      "test_flocking", "test_compiled_swarm", "test_metrics"),
    m("bump-ramp", LAW, "    return (math.cos(math.pi * t) + 1.0) * 0.5",
      "    return (math.cos(math.pi * t) + 1.0) * 0.45", "test_flocking", "test_metrics"),
    m("law-navigation-damping", LAW,
      "    return law.c1 * (gx - qx) - law.c2 * px, law.c1 * (gy - qy) - law.c2 * py",
      "    return law.c1 * (gx - qx) + law.c2 * px, law.c1 * (gy - qy) + law.c2 * py",
      "test_flocking", "test_compiled_swarm"),
    m("law-mirror-load", LAW,
      "pair_finish(-dx, -dy, -dpx, -dpy, n_users[a], sq, root, a_ij, psi, law)",
      "pair_finish(-dx, -dy, -dpx, -dpy, n_users[b], sq, root, a_ij, psi, law)",
      "test_compiled_swarm"),
    m("knowledge-slot-hint", "cosim/sim/beacons.py",
      "        hint = last_slot[rid] + 1 if sender > last_sender[rid] >= 0 else 0",
      "        hint = last_slot[rid] + 1 if last_sender[rid] >= 0 else 0",
      "test_knowledge_sparse", "test_compiled_swarm"),
    m("controller-timeout", LAW, "\n            if t_us < since_us:",
      "\n            if t_us < since_us - 10_000_000:",
      "test_engine", "test_compiled_swarm"),
    m("controller-timeout-parallel", LAW, "\n        if t_us < since_us:",
      "\n        if t_us < since_us - 10_000_000:", "test_threads"),
    # --- matching, clustering, metrics (method.md §3, §4, §10)
    m("matching-capacity", "cosim/swarm/matching.py",
      "    keep = keep_nearest(mp, _pair_d2(c, msd, mp), c.n_maps, n_max)",
      "    keep = keep_nearest(mp, _pair_d2(c, msd, mp), c.n_maps, n_max + 1)", "test_matching"),
    m("served-count-capacity", "cosim/sim/kernel.py",
      "        return int(np.minimum(n_users, params.n_max).sum())",
      "        return int(n_users.sum())", "test_kernel", "test_metrics"),
    m("nearest-radius", "cosim/swarm/nearest.py", "            inside = lead_d < radius_sq",
      "            inside = lead_d < 1.1 * radius_sq", "test_matching", "test_compiled_swarm",
      "test_nearest_local"),
    m("lloyd-mean", "cosim/swarm/clustering.py", "            out[c, 0] = sx[c] / count[c]",
      "            out[c, 0] = sx[c] / (count[c] + 1.0)", "test_compiled_swarm", "test_kernel"),
    m("lloyd-iters", "cosim/swarm/clustering.py", "        for _ in range(iters):",
      "        for _ in range(1):", "test_compiled_swarm", "test_runs_inside"),
    m("metric-info-penetration", "cosim/swarm/metrics.py",
      "    return float(np.mean(1.0 - 1.0 / (1.0 + tau * d)))",
      "    return float(np.mean(1.0 - 1.0 / (1.0 + d)))", "test_metrics"),
    m("metric-fiedler-weights", "cosim/swarm/metrics.py",
      "    return 1, smallest_two(np.asarray(A, dtype=float))[1], lam2_unweighted",
      "    return 1, smallest_two(binary)[1], lam2_unweighted", "test_metrics"),
    m("metric-coverage", "cosim/swarm/metrics.py",
      "    return served / m_total if m_total else 0.0",
      "    return served / (m_total + 1) if m_total else 0.0", "test_metrics", "test_kernel"),
    # --- MAVLink: CRC, field layouts, sequence numbers, type_mask
    m("crc-extra", "cosim/mavlink/wire.py",
      "        crc[r] = (c >> 8) ^ table[(c ^ crc_extra) & 0xFF]\n    return crc",
      "        crc[r] = c\n    return crc", "test_mavcodec"),
    m("crc-extra-blocks", "cosim/mavlink/wire.py",
      "    for r in range(r0, r1):\n        c = crc[r]\n"
      "        crc[r] = (c >> 8) ^ table[(c ^ crc_extra) & 0xFF]",
      "    for r in range(r0, r1):\n        c = crc[r]\n        crc[r] = c", "test_threads"),
    m("setpoint-x-field", "cosim/sim/vehicle_link.py",
      "        wire.write_f32(frames, k, at.x, x, scratch)",
      "        wire.write_f32(frames, k, at.x, y, scratch)", "test_compiled_swarm",
      "test_cosim_e2e"),
    m("telemetry-vx-field", "vehicles/endpoint.py",
      "        wire.write_f32(frames, k, at.vx, p[v, 0], scratch)",
      "        wire.write_f32(frames, k, at.vx, p[v, 1], scratch)", "test_compiled_vehicles",
      "test_endpoint"),
    m("sequence-number", "cosim/mavlink/wire.py", "    rows[r, 4] = seq & 0xFF",
      "    rows[r, 4] = (seq + 1) & 0xFF", "test_compiled_swarm", "test_compiled_vehicles",
      "test_engine"),
    m("type-mask-ignore-bit", "vehicles/endpoint.py",
      "            use[m, v, 0] = (mask & (1 << (3 * m))) == 0",
      "            use[m, v, 0] = (mask & (1 << (3 * m))) != 0", "test_endpoint",
      "test_dynamics"),
    # --- vehicles
    m("autopilot-speed-limit", "vehicles/dynamics.py",
      "        px, py = limit_norm(p[v, 0] + dt_s * ax_, p[v, 1] + dt_s * ay_, max_speed)",
      "        px, py = limit_norm(p[v, 0] + dt_s * ax_, p[v, 1] + dt_s * ay_, 2.0 * max_speed)",
      "test_dynamics"),
    m("autopilot-gust-std", "vehicles/dynamics.py", "        return self.gust_std * np.stack(",
      "        return 2.0 * self.gust_std * np.stack(", "test_dynamics", "test_vehicle_stats"),
    m("ideal-zoh", "vehicles/dynamics.py",
      "        zoh_q = qi + dt_s * pi + 0.5 * dt_s * dt_s * acc",
      "        zoh_q = qi + dt_s * pi + dt_s * dt_s * acc", "test_dynamics", "test_engine"),
    # --- radio and ground link
    m("radio-bump-squared", "radio/models.py",
      "        row, col, _, prob = self.reach(pos, senders, receivers)\n"
      "        return Links(row, col, rng.random(len(prob)) < prob)\n",
      "        row, col, _, prob = self.reach(pos, senders, receivers)\n"
      "        return Links(row, col, rng.random(len(prob)) < prob * prob)\n",
      "test_radio", "test_medium_sparse"),
    m("radio-ge-bad-pdr", "radio/models.py", "np.minimum(prob, self.bad_pdr)", "0.0",
      "test_radio", "test_radio_stats"),
    m("radio-range-cutoff", "radio/models.py",
      "        row, col, _ = links_within(pos, senders, receivers, self.r_m)",
      "        row, col, _ = links_within(pos, senders, receivers, 1.5 * self.r_m)",
      "test_radio", "test_medium_sparse"),
    m("radio-jamming-window", "radio/models.py",
      "            if e.t_start_s <= t_s < e.t_end_s:", "            if e.t_start_s > t_s:",
      "test_radio", "test_runs_inside"),
    m("radio-latency", "radio/medium.py",
      "        return np.rint((self.latency_s + airtime) * 1e6)",
      "        return np.rint((airtime) * 1e6)", "test_radio"),
    m("radio-airtime", "radio/medium.py", "bits / self.bitrate_bps",
      "bits / (2.0 * self.bitrate_bps)", "test_radio"),
    m("ground-lossy-inverted", "radio/ground.py",
      "        return reach, rng.random(reach.shape) < self.pdr",
      "        return reach, rng.random(reach.shape) >= self.pdr", "test_radio_stats"),
    # --- failures, outputs, tlog, replay
    m("failure-targeted-order", "cosim/sim/world.py",
      "    order = np.lexsort((alive_idx, -degree))",
      "    order = np.lexsort((alive_idx, degree))", "test_kernel", "test_engine"),
    m("recovery-inverted", "cosim/observe/output.py",
      "        out[name] = float(a / b) if b and not math.isnan(b) else math.nan",
      "        out[name] = float(b / a) if b and not math.isnan(b) else math.nan",
      "test_recovery"),
    m("sweep-median", "cosim/app/sweep.py", "statistics.median(", "statistics.mean(", "test_sweep"),
    m("tlog-stamp-endianness", "cosim/mavlink/tlog.py",
      'np.frombuffer(int(t_us).to_bytes(STAMP_LEN, "big")',
      'np.frombuffer(int(t_us).to_bytes(STAMP_LEN, "little")', "test_tlog"),
    m("tlog-stamp-endianness-small", "cosim/mavlink/tlog.py",
      '        stamp = int(t_us).to_bytes(STAMP_LEN, "big")\n        data, bounds',
      '        stamp = int(t_us).to_bytes(STAMP_LEN, "little")\n        data, bounds', "test_tlog"),
    m("figure-series", "cosim/observe/figures.py", '    ax.plot(t, m["coverage"], color=',
      '    ax.plot(t, m["info_penetration"], color=', "test_figures"),
    m("served-mask-capacity", "cosim/swarm/matching.py",
      "    room = n_max  # what the bucket still serves",
      "    room = n_max + 1  # what the bucket still serves", "test_matching", "test_figures",
      "test_record"),
    m("served-mask-ties", "cosim/swarm/matching.py",
      "        if dist[k] > cut or (dist[k] == cut and room <= 0):",
      "        if dist[k] > cut or (dist[k] == cut and room > 0):", "test_record", "test_matching"),
    m("paper-navigation-gain", "cosim/core/params.py",
      '    c1: Real = Field(0.2, ge=0.0,', '    c1: Real = Field(0.05, ge=0.0,', "test_paper"),
    # --- baselines (method.md §12)
    m("baseline-packing-spacing", "cosim/swarm/baselines.py",
      "    spacing_m = region_m / (rho_L + 0.5)", "    spacing_m = region_m / (rho_L + 0.25)",
      "test_baselines"),
    m("baseline-weiszfeld-weights", "cosim/swarm/baselines.py",
      "    w = np.where(coincide, 0.0, 1.0 / np.where(coincide, 1.0, d))",
      "    w = np.where(coincide, 0.0, np.where(coincide, 1.0, d))", "test_baselines"),
    # --- cosim serve: the PX4 layer and the UDP edge
    m("px4-armed-flag", "vehicles/px4/telemetry.py",
      "np.where(s.armed[ids], mav.MAV_MODE_FLAG_SAFETY_ARMED, 0)",
      "np.where(s.armed[ids], 0, mav.MAV_MODE_FLAG_SAFETY_ARMED)", "test_serve"),
    m("px4-offboard-loss", "vehicles/px4/state.py",
      'return c is not None and t_s - c.t_s <= self.param_values[i]["COM_OF_LOSS_T"]',
      'return c is not None and t_s - c.t_s <= 10 * self.param_values[i]["COM_OF_LOSS_T"]',
      "test_serve"),
    m("px4-gcs-rate-cap", "vehicles/px4/streams.py", "rates = {k: min(hz, GCS_MAX_HZ) for k, hz",
      "rates = {k: max(hz, GCS_MAX_HZ) for k, hz", "test_serve"),
    # --- missions, geofence, standard modes, time (issue 20)
    m("mission-no-rerequest", "vehicles/px4/mission_transfer.py",
      "        elif t.upload and t_s - t.last_sent_s >= RETRY_S:",
      "        elif False:", "test_mission_protocol"),
    m("mission-acceptance-radius", "vehicles/px4/mission_flight.py",
      "    return 0 <= dist_m <= radius_m and alt_ok",
      "    return 0 <= dist_m <= 2 * radius_m and alt_ok",
      "test_mission_flight", "test_serve_missions"),
    m("mission-jump-repeats", "vehicles/px4/mission_flight.py",
      "            prog.jumps[key] = left - 1", "            prog.jumps[key] = left",
      "test_mission_flight"),
    m("mission-hold-time", "vehicles/px4/mission_flight.py",
      "        if cmd == mav.MAV_CMD_NAV_LOITER_UNLIM or t_s < prog.hold_until_s[i]:",
      "        if cmd == mav.MAV_CMD_NAV_LOITER_UNLIM:", "test_mission_flight"),
    m("fence-exclusion-ignored", "vehicles/px4/fence.py",
      "    return (not included or any(included)) and not excluded",
      "    return not included or any(included)", "test_mission_flight"),
    m("rally-nearest", "vehicles/px4/rally.py",
      "    nearest = candidates[np.argmin(", "    nearest = candidates[np.argmax(",
      "test_mission_flight", "test_serve_missions"),
    m("mode-change-not-announced", "vehicles/px4/standard_modes.py",
      "    changed = np.flatnonzero(words != last)", "    changed = np.flatnonzero(words != words)",
      "test_qgc_connect"),
    m("timesync-speed", "vehicles/px4/timesync.py", "        return t_s / self.speed",
      "        return t_s", "test_qgc_connect"),
    m("external-stream-lead", "cosim/live/external.py",
      "        return fresh and now_s - self.stream_since_s >= STREAM_LEAD_S",
      "        return fresh", "test_external_link"),
    m("udp-unknown-ids", "cosim/live/udp.py", '            if kind.startswith("UNKNOWN_"):',
      '            if kind.startswith("UNKNOWN_X"):', "test_serve"),
    m("replay-positions", "cosim/observe/timeline.py",
      '    xy = np.stack([tel["x"][src], tel["y"][src]], axis=-1)',
      '    xy = np.stack([tel["y"][src], tel["x"][src]], axis=-1)', "test_replay"),
    # --- consensus centres (docs/consensus.md)
    m("consensus-no-running-sums", "cosim/swarm/consensus.py",
      "        delta = totals - np.where(same, self.last[pos], 0.0)",
      "        delta = totals - np.where(same, 0.0 * self.last[pos], 0.0)", "test_consensus"),
    m("consensus-stale-epoch", "cosim/swarm/consensus.py",
      "        ok = e[pick] == self.epoch[r[pick]]", "        ok = e[pick] <= self.epoch[r[pick]]",
      "test_consensus"),
    m("consensus-keep-share", "cosim/swarm/consensus.py",
      "        share = self.mass[ids] / (d + 1.0)", "        share = self.mass[ids] / d.clip(1.0)",
      "test_consensus"),
    m("consensus-new-link-takes-all", "cosim/swarm/consensus.py",
      "        return np.where(kept[:, None], delta, 0.0)", "        return delta",
      "test_consensus"),
    m("consensus-range", "cosim/sim/agreement.py", "    return dx * dx + dy * dy <= r_m * r_m",
      "    return dx * dx + dy * dy <= 4.0 * r_m * r_m", "test_consensus_run"),
    m("outage-still-sends", "cosim/sim/engine.py",
      "        if self.ground_dead:\n            return", "        if False:\n            return",
      "test_consensus_run"),
    # --- issue 22: what the suite did not notice
    m("run-hash-without-mode", "cosim/app/sweepfile.py",
      '    text = json.dumps({"params": params, "seed": seed, "mode": mode}, sort_keys=True)',
      '    text = json.dumps({"params": params, "seed": seed}, sort_keys=True)',
      "test_run_hash", "test_sweep_file"),
    m("px4-body-frame-minus-yaw", "vehicles/px4/offboard.py",
      "    c, sn = math.cos(s.yaw_rad[i]), math.sin(s.yaw_rad[i])",
      "    c, sn = math.cos(s.yaw_rad[i]), -math.sin(s.yaw_rad[i])", "test_serve_body_frame"),
    m("udp-peer-flood-evicts", "cosim/live/udp.py",
      "        loose = [a for a in heard if not (heard[a] - first[a] >= SESSION_S and",
      "        loose = [a for a in heard if True or not (heard[a] - first[a] >= SESSION_S and",
      "test_peer_flood"),
    # --- issue 23: threads
    m("refresh-counts-not-kept", "cosim/swarm/nearest.py",
      "    _recount(before, nearest, counts)\n    return searched",
      "    return searched", "test_nearest_local", "test_matching"),
    m("walk-chunk-offset", "cosim/swarm/underlay.py",
      "            gen.bit_generator.advance(a * width)",
      "            gen.bit_generator.advance(a)", "test_threads"),
    m("walk-stream-left-behind", "cosim/swarm/underlay.py",
      "        self.rng.bit_generator.advance(y.size)", "        self.rng.bit_generator.advance(1)",
      "test_threads"),
    m("crc-block-short", "cosim/mavlink/wire.py",
      "        lo, hi = b * CRC_BLOCK, min(n, (b + 1) * CRC_BLOCK)",
      "        lo, hi = b * CRC_BLOCK, min(n, (b + 1) * CRC_BLOCK - 1)",
      "test_mavcodec", "test_threads"),
    m("law-rows-unsorted-as-sorted", LAW,
      "        if k and i[k] < i[k - 1]:\n            return np.empty(0, dtype=np.int64)",
      "        if False:\n            return np.empty(0, dtype=np.int64)",
      "test_compiled_swarm"),
    # --- issue 24: flat memory
    m("tlog-late-network-no-prefix", "cosim/mavlink/tlog.py",
      "            self._shared.seek(0)\n            shutil.copyfileobj(self._shared, fh)",
      "            self._shared.seek(0, 2)\n            shutil.copyfileobj(self._shared, fh)",
      "test_tlog"),
    m("rxcount-fold-drops-old", "cosim/sim/reports.py",
      "        weights = np.concatenate([self._counts, np.ones(self._pending_len, np.int64)])",
      "        weights = np.concatenate([0 * self._counts, np.ones(self._pending_len, np.int64)])",
      "test_knowledge_sparse"),
    m("sweep-pool-forked", "cosim/app/sweep.py",
      '    context = multiprocessing.get_context("spawn") if threaded else None',
      "    context = None", "test_threads"),
    m("sweep-threads-oversubscribed", "cosim/app/run_threads.py",
      "    if workers * requested > cpus and not force:", "    if False:", "test_threads"),
)  # fmt: skip


# ----------------------------------------------------------------------------- the tree


def module_of(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def importers(root: Path) -> dict[str, set[str]]:
    """module → the first-party modules that import it (directly), by their source."""
    files = {module_of(p, root): p for pkg in PACKAGES for p in (root / pkg).rglob("*.py")}
    out: dict[str, set[str]] = {name: set() for name in files}
    for name, path in files.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                targets = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
            for t in targets:
                if t in out and t != name:
                    out[t].add(name)
    return out


def dependants(module: str, root: Path) -> set[str]:
    """The module and every module that imports it, transitively."""
    graph, seen, todo = importers(root), {module}, [module]
    while todo:
        for user in graph.get(todo.pop(), ()):
            if user not in seen:
                seen.add(user)
                todo.append(user)
    return seen


def drop_numba_cache(root: Path, modules: set[str]) -> None:
    """Delete numba's cached machine code of these modules (it would outlive a patch)."""
    for name in modules:
        path = root.joinpath(*name.split("."))
        src = path / "__init__.py" if path.is_dir() else path.with_suffix(".py")
        for f in (src.parent / "__pycache__").glob(f"{src.stem}.*.nb[ic]"):
            f.unlink()


def copy_tree(dst: Path) -> None:
    """Sources, tests and numba's warm cache (mtimes kept: numba checks them)."""
    ignore = shutil.ignore_patterns(".pytest_cache", ".hypothesis", "*.pyc")
    for name in COPIED:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dst / name, ignore=ignore, copy_function=shutil.copy2)
        else:
            shutil.copy2(src, dst / name)


class PatchError(RuntimeError):
    """A mutant whose text is no longer in its file exactly once."""


def apply(mutant: Mutant, root: Path) -> None:
    path = root / mutant.path
    text = path.read_text(encoding="utf-8")
    count = text.count(mutant.old)
    if count != 1:
        raise PatchError(
            f"mutant {mutant.name}: patch does not apply to {mutant.path} "
            f"(its text occurs {count} times, must be once)"
        )
    path.write_text(text.replace(mutant.old, mutant.new), encoding="utf-8")


# ----------------------------------------------------------------------------- running


@dataclass
class Outcome:
    mutant: str
    verdict: str  # killed, survived, timeout, error
    by: str
    seconds: float


FAILED = re.compile(r"^(?:FAILED|ERROR) (.+?)(?: - .*)?$", re.M)


def run_tests(root: Path, tests: tuple[str, ...]) -> tuple[int, str, bool]:
    env = {**os.environ, "PYTHONPATH": str(root), "CI": "1", "PYTHONDONTWRITEBYTECODE": "1"}
    cmd = [sys.executable, "-m", "pytest", *tests, "-q", "-rfE", "--maxfail=3",
           "-p", "no:cacheprovider", "-o", "addopts="]  # fmt: skip
    try:
        done = subprocess.run(
            cmd, cwd=root, env=env, capture_output=True, text=True, timeout=TIMEOUT_S
        )
    except subprocess.TimeoutExpired:
        return -1, "", True
    return done.returncode, done.stdout + done.stderr, False


def missing_tests(mutant: Mutant) -> list[str]:
    return [t for t in mutant.tests if not (ROOT / t).is_file()]


def run_mutant(mutant: Mutant) -> Outcome:
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix=f"mutant-{mutant.name}-") as tmp:
        root = Path(tmp)
        copy_tree(root)
        apply(mutant, root)
        drop_numba_cache(root, dependants(module_of(root / mutant.path, root), root))
        code, out, timed_out = run_tests(root, mutant.tests)
    seconds = time.perf_counter() - t0
    if timed_out:
        return Outcome(mutant.name, "timeout", f"no end within {TIMEOUT_S} s", seconds)
    failed = FAILED.findall(out)
    if code == 1:  # tests ran and some failed
        by = ", ".join(_short(f) for f in failed[:2]) or "(failures, names not parsed)"
        return Outcome(mutant.name, "killed", by, seconds)
    if code == 0:
        return Outcome(mutant.name, "survived", "", seconds)
    last = out.strip().splitlines()[-1] if out.strip() else f"exit {code}"
    return Outcome(mutant.name, "error", last[:100], seconds)


def _short(test_id: str) -> str:
    return test_id.removeprefix("tests/").replace(".py::", "::")


def baseline(tests: list[str]) -> None:
    """The selected tests pass on an unpatched copy (else every mutant looks killed)."""
    with tempfile.TemporaryDirectory(prefix="mutant-baseline-") as tmp:
        root = Path(tmp)
        copy_tree(root)
        code, out, _ = run_tests(root, tuple(tests))
        where = subprocess.run(
            [sys.executable, "-c", "import cosim; print(cosim.__file__)"],
            cwd=root, env={**os.environ, "PYTHONPATH": str(root)}, capture_output=True,
            text=True, check=True,
        ).stdout.strip()  # fmt: skip
    if not where.startswith(str(root)):
        raise SystemExit(f"mutants: the copy imports {where}, not its own tree")
    if code != 0:
        tail = "\n".join(out.strip().splitlines()[-5:])
        raise SystemExit(f"mutants: the unpatched tests fail, fix them first:\n{tail}")


def table(outcomes: list[Outcome]) -> str:
    width = max(len(o.mutant) for o in outcomes)
    lines = [f"{'mutant':<{width}}  verdict   seconds  killed by", "-" * (width + 60)]
    for o in outcomes:
        lines.append(f"{o.mutant:<{width}}  {o.verdict:<8}  {o.seconds:7.1f}  {o.by}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2, help="mutants run at once (default 2)")
    ap.add_argument("--only", nargs="+", metavar="NAME", help="run only these mutants")
    ap.add_argument("--check", action="store_true", help="only check that every patch applies")
    ap.add_argument("--no-baseline", action="store_true", help="skip the unpatched run")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="mutants: %(message)s")
    chosen = [x for x in MUTANTS if not args.only or x.name in args.only]
    unknown = set(args.only or ()) - {x.name for x in MUTANTS}
    if unknown:
        raise SystemExit(f"mutants: no mutant named {', '.join(sorted(unknown))}")
    problems = []
    for mutant in chosen:
        count = (ROOT / mutant.path).read_text(encoding="utf-8").count(mutant.old)
        if count != 1:
            problems.append(f"mutant {mutant.name}: patch does not apply to {mutant.path} "
                            f"(its text occurs {count} times, must be once)")  # fmt: skip
        if missing_tests(mutant):
            missing = ", ".join(missing_tests(mutant))
            problems.append(f"mutant {mutant.name}: no test file {missing}")
    if problems:
        sys.stderr.write("\n".join(problems) + "\n")
        return 2
    if args.check:
        log.info("%d mutants: every patch applies once, every test file exists", len(chosen))
        return 0
    t0 = time.perf_counter()
    if not args.no_baseline:
        baseline(sorted({t for x in chosen for t in x.tests}))
        log.info("baseline: the selected tests pass unpatched (%.0f s)", time.perf_counter() - t0)
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [pool.submit(run_mutant, x) for x in chosen]
        outcomes = []
        for f in futures:
            outcomes.append(f.result())
            o = outcomes[-1]
            log.info("%s: %s (%.0f s)", o.mutant, o.verdict, o.seconds)
    sys.stdout.write(table(outcomes) + "\n")
    killed = sum(o.verdict == "killed" for o in outcomes)
    sys.stdout.write(
        f"{killed} of {len(outcomes)} mutants killed in {time.perf_counter() - t0:.0f} s\n"
    )
    return 0 if killed == len(outcomes) else 1


if __name__ == "__main__":
    raise SystemExit(main())
