"""The compiled vehicle and radio loops equal their numpy references bit for bit
(`tests/reference/vehicles.py`)."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from cosim.core.params import Params
from cosim.mavlink.messages import SETPOINT, sysid_of
from cosim.mavlink.px4modes import SETPOINT_TYPE_MASK
from cosim.vehicles.dynamics import AutopilotDynamics, Setpoints
from cosim.vehicles.endpoint import FleetEndpoint
from tests.reference.vehicles import NumpyAutopilot, NumpyEndpoint


def _setpoints(n: int, rng: np.random.Generator, mixed: bool) -> Setpoints:
    sp = Setpoints(n)
    sp.pos[:] = rng.normal(0, 20, (n, 2))
    sp.vel[:] = rng.normal(0, 3, (n, 2))
    sp.acc[:] = rng.normal(0, 2, (n, 2))
    sp.use[:] = rng.random(sp.use.shape) < 0.6 if mixed else True
    sp.t_target_s[:] = rng.uniform(0.9, 1.1, n)
    return sp


@pytest.mark.parametrize("mixed", [False, True])
@pytest.mark.parametrize("subset", [False, True])
@pytest.mark.parametrize("gust", [0.0, 0.4])
def test_autopilot_compiled_equals_numpy(mixed, subset, gust):
    n, rng = 40, np.random.default_rng(int(mixed) + 2 * int(subset))
    params = Params(gust_std_mps2=gust, max_accel_mps2=6.0, max_speed_mps=4.0)
    sp = _setpoints(n, rng, mixed)
    q0, p0 = rng.normal(0, 20, (n, 2)), rng.normal(0, 3, (n, 2))
    idx = np.arange(n)[::2] if subset else np.arange(n)
    runs = []
    for model in (AutopilotDynamics, NumpyAutopilot):
        dyn = model(params, n, [np.random.default_rng(i) for i in range(n)])
        q, p = q0.copy(), p0.copy()
        for k in range(30):
            dyn.step(q, p, sp, idx, 1.0 + 0.01 * k, 0.01)
        runs.append((q, p, dyn.accel))
    for got, want in zip(*runs, strict=True):
        np.testing.assert_array_equal(got, want)
    assert not np.array_equal(runs[0][0], q0)  # it did move


def _setpoint_batch(link: np.ndarray, rng: np.random.Generator):
    """Setpoint frames to the vehicles on `link`, a few of them refusable in each way."""
    n = len(link)
    mask = np.full(n, SETPOINT_TYPE_MASK)
    some = rng.random(n) < 0.3
    mask[some] |= rng.choice([1 | 2, 8 | 16, 64 | 128, 512, 4095], some.sum())
    target = sysid_of(link).astype(np.int64)
    target[rng.random(n) < 0.1] = 0  # broadcast target: accepted
    target[rng.random(n) < 0.1] += 1
    comp = np.where(rng.random(n) < 0.1, 7, 1)
    frame = np.where(rng.random(n) < 0.1, mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_LOCAL_NED)
    fields = {
        "time_boot_ms": rng.integers(0, 10**6, n),
        "target_system": target,
        "target_component": comp,
        "coordinate_frame": frame,
        "type_mask": mask,
        **{k: rng.normal(0, 10, n) for k in ("x", "y", "vx", "vy", "afx", "afy")},
    }
    batch = SETPOINT.pack(fields, sysid=200, compid=191)
    buf = batch.buf.copy()
    buf[batch.offsets[3] + 12] ^= 0x10  # one bad checksum
    return type(batch)(buf, batch.offsets)


@pytest.mark.parametrize("seed", range(4))
def test_setpoint_receive_compiled_equals_numpy(seed):
    n, rng = 30, np.random.default_rng(seed)
    link = rng.permutation(n)
    link[-1] = link[0]  # two frames for one vehicle: the later one wins
    batch = _setpoint_batch(link, rng)
    ends = []
    for endpoint in (FleetEndpoint, NumpyEndpoint):
        ep = endpoint(n, 10.0)
        ok = ep.receive_setpoints(batch, link, 2.0)
        sp = ep.setpoints
        ends.append((ok, sp.pos, sp.vel, sp.acc, sp.use, sp.t_target_s, ep.counters, ep.refusals))
    fast, slow = ends
    for got, want in zip(fast[:6], slow[:6], strict=True):
        np.testing.assert_array_equal(got, want)
    assert fast[6] == slow[6] and fast[7] == slow[7]
    assert 0 < fast[0].sum() < n


@pytest.mark.parametrize("subset", [False, True])
def test_compiled_telemetry_frames_equal_the_codec(subset):
    n, rng = 30, np.random.default_rng(8)
    q, p = rng.normal(0, 50, (n, 2)), rng.normal(0, 3, (n, 2))
    p[3] = 0.0  # a vehicle at rest: its frame truncates shorter
    idx = np.arange(n)[::3] if subset else np.arange(n)
    fast, slow = FleetEndpoint(n, 12.5), NumpyEndpoint(n, 12.5)
    for t_ms in (0, 1234, 2**32 - 1):
        assert fast.telemetry(q, p, idx, t_ms).frames() == slow.telemetry(q, p, idx, t_ms).frames()
    for ep in (fast, slow):  # past uint32: both refuse the same way
        with pytest.raises(OverflowError):
            ep.telemetry(q, p, idx, 2**32)
