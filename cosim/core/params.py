"""Typed, validated run parameters: the paper's Table I as defaults (method.md §8), in one place."""

from __future__ import annotations

import math
import numbers
from functools import cached_property
from typing import Annotated, Any, Literal, NamedTuple

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator


def _what(value: object) -> str:
    """What a value is, for a message: "a string", "a float", "a bool", …"""
    if isinstance(value, bool):
        return "a bool"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, numbers.Integral):
        return "an integer"
    if isinstance(value, numbers.Real):
        return "a float"
    if isinstance(value, list | tuple):
        return "a list"
    if isinstance(value, dict):
        return "a table"
    return f"a {type(value).__name__}"


def _real(value: object) -> object:
    """A float key takes a number (an integer too: nothing is lost), never a string or bool."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        return value
    raise ValueError(f"a number is needed, not {_what(value)}")


def _integral(value: object) -> int:
    """An integer key takes an integer, never a float (not even 40.0), string or bool."""
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        return int(value)  # numpy's integers too
    raise ValueError(f"an integer is needed, not {_what(value)}")


def _boolean(value: object) -> bool:
    """A bool key takes true or false, never 0/1 or "yes"."""
    numpy_bool = type(value).__module__ == "numpy" and "bool" in type(value).__name__
    if isinstance(value, bool) or numpy_bool:
        return bool(value)
    raise ValueError(f"true or false is needed, not {_what(value)}")


#: The key types, strict: no string → number, float → int or number → bool coercion
#: (pydantic's lax mode would take "5" for 5.0 and 40.0 for 40). An int for a float is
#: taken (TOML writes `duration_s = 25`); lists for tuples too (TOML has only arrays).
Real = Annotated[float, BeforeValidator(_real)]
Int = Annotated[int, BeforeValidator(_integral)]
Bool = Annotated[bool, BeforeValidator(_boolean)]
Point = tuple[Real, Real]
Cov = tuple[Real, Real]


def _bad(key: str, value: object, allowed: str) -> str:
    """The one-line message of a cross-field check: key, value and what is allowed."""
    return f"key {key!r}: value {value!r} is not allowed: {allowed}"


#: Every time and period is at most this [s]: the co-simulation clock counts int64 µs,
#: and sums of a few times (t + latency + airtime, t − timeout) must stay inside it.
MAX_TIME_S = 1.0e9
#: Keys `Params._consistent` bounds by MAX_TIME_S (failure and jamming times too).
TIME_KEYS = (
    "ts", "duration_s", "sample_period_s", "window_s", "beacon_period_s", "centroid_period_s",
    "neighbor_timeout_s", "latency_s", "control_period_s", "autopilot_tau_s", "offboard_loss_s",
    "consensus_epoch_s", "ground_outage",
)  # fmt: skip
DEBUG_FLOATS = 58  # DEBUG_FLOAT_ARRAY.data: float[58] (the beacon's room)
CONSENSUS_FIRST = 5  # beacon data[5]: the epoch number; data[6 : 6 + 3k]: the running totals
MAX_FRAME_BITS = 8 * 280  # the longest MAVLink 2 frame (signed), for the airtime bound
#: Rules across keys that `Params._consistent` checks, as `cosim keys` states them.
TICK_KEYS = ("ts", "sample_period_s", "beacon_period_s", "centroid_period_s", "control_period_s")
RULES = {
    **{key: "≤ 1e9" + (", ≥ 1 µs" if key in TICK_KEYS else "") for key in TIME_KEYS},
    "d": "< r",
    "duration_s": "≤ 1e9, ≤ 1e8·ts",
    "bitrate_bps": "or inf (no airtime), a frame's airtime ≤ 1e9 s",
    "msd_vars_m2": "each > 0, one per msd_means_m",
    "group_goals_m": "one per msd_means_m",
    "init_pos_box_m": "low ≤ high",
    "init_vel_box_mps": "low ≤ high",
    "eps": "ε·r² finite",
    "telemetry_hz": "1/telemetry_hz ≥ 1 µs",
    "failures": "each t_s ≤ 1e9",
    "jamming": "each t_start_s ≤ t_end_s ≤ 1e9",
}


class LawConstants(NamedTuple):
    """The control law's constants (method.md §1–5), read by name in the compiled law."""

    eps: float  # σ-norm ε [1/m]
    r_sigma: float  # ‖r‖_σ
    d_sigma: float  # ‖d‖_σ
    gamma: float  # bump plateau γ
    a: float  # sigmoid a, also the load gain [m/s²]
    b: float  # sigmoid b [m/s²]
    n_max: float  # N_max
    nmax_sigma: float  # ‖N_max‖_σ
    repulsive: bool  # Ψ clipped at 0 (pair_force = "repulsive")
    r2: float  # r² [m²]
    c1: float  # navigation position gain [1/s²]
    c2: float  # navigation velocity gain [1/s]


class FailureEvent(BaseModel):
    """MAPs that fail permanently at `t_s` (method.md §9)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    t_s: Real = Field(10.0, ge=0.0, description="failure time [s]")
    fraction: Real = Field(
        0.2, ge=0.0, lt=1.0, description="fraction of the alive MAPs that fail [1]"
    )
    kind: Literal["random", "targeted"] = Field(
        "random", description="random: uniform choice; targeted: highest degree first"
    )


class JammingEvent(BaseModel):
    """A disk in which all D2D delivery fails between `t_start_s` and `t_end_s`."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    center_m: Point = Field((0.0, 0.0), description="disk centre (x, y) [m]")
    radius_m: Real = Field(30.0, gt=0.0, description="disk radius [m]")
    t_start_s: Real = Field(10.0, ge=0.0, description="jamming start [s]")
    t_end_s: Real = Field(15.0, ge=0.0, description="jamming end [s]")

    @model_validator(mode="after")
    def _ordered(self) -> JammingEvent:
        if self.t_end_s < self.t_start_s:
            raise ValueError(
                _bad("t_end_s", self.t_end_s, f"must be ≥ t_start_s = {self.t_start_s}")
            )
        return self


class Params(BaseModel):
    """Every parameter of a run; defaults are the paper's Table I and Section V."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    # --- the paper's Table I -------------------------------------------------
    M: Int = Field(2000, ge=1, description="number of MSDs (ground devices) [1]")
    L: Int = Field(80, ge=1, description="number of MAPs (UAV access points) [1]")
    r: Real = Field(24.0, gt=0.0, description="communication / coverage range [m]")
    d: Real = Field(20.0, gt=0.0, description="desired inter-MAP distance, < r [m]")
    eps: Real = Field(0.1, gt=0.0, description="σ-norm parameter ε [1/m]")
    n_max: Int = Field(80, ge=1, description="MSDs one MAP can serve, N_max [1]")
    h: Real = Field(20.0, ge=0.0, description="MAP altitude [m]")
    k: Int = Field(3, ge=1, description="number of cluster centres K [1]")
    a: Real = Field(5.0, gt=0.0, description="sigmoid φ parameter a, also load gain [m/s²]")
    b: Real = Field(5.0, gt=0.0, description="sigmoid φ parameter b [m/s²]")
    c1: Real = Field(0.2, ge=0.0, description="navigation position gain [1/s²]")
    c2: Real = Field(0.1, ge=0.0, description="navigation velocity gain [1/s]")
    s: Real = Field(0.2, ge=0.0, description="MSD random-walk step size per step [m]")
    tau: Real = Field(1.0, gt=0.0, description="information spreading rate τ [1]")
    ts: Real = Field(0.01, gt=0.0, description="control / integration step T_s [s]")
    gamma: Real = Field(0.2, ge=0.0, le=1.0, description="bump function plateau γ [1]")
    duration_s: Real = Field(25.0, gt=0.0, description="simulated duration [s]")

    # --- decisions where the paper is ambiguous (docs/method.md) -----------------------
    pair_force: Literal["repulsive", "lattice"] = Field(
        "repulsive", description="Ψ reading: repulsive-only (text) or lattice (formula)"
    )
    matching: Literal["nearest", "capacitated"] = Field(
        "nearest", description="MSD-MAP matching rule (method.md §3)"
    )
    coverage_distance: Literal["planar", "slant"] = Field(
        "planar", description="distance used for coverage (method.md §3)"
    )

    # --- scenario: MSD population, mobility, initial MAP state ---------------
    msd_means_m: tuple[Point, ...] = Field(
        ((50.0, 20.0), (0.0, -50.0), (-40.0, 40.0)),
        description="Gaussian-mixture means of the MSD population [m]",
    )
    msd_vars_m2: tuple[Cov, ...] = Field(
        ((200.0, 100.0), (500.0, 200.0), (150.0, 300.0)),
        description="diagonal covariances (var_x, var_y) of the mixture components [m²]",
    )
    mobility: Literal["random-walk", "static", "group-drift"] = Field(
        "random-walk", description="MSD mobility model (method.md §7)"
    )
    group_goals_m: tuple[Point, ...] = Field(
        ((80.0, 60.0), (20.0, -90.0), (-90.0, 10.0)),
        description="group-drift goal point of each mixture component [m]",
    )
    group_speed_mps: Real = Field(1.0, ge=0.0, description="group-drift speed [m/s]")
    init_pos_box_m: tuple[Real, Real] = Field(
        (-100.0, 100.0), description="initial MAP positions uniform on this square [m]"
    )
    init_vel_box_mps: tuple[Real, Real] = Field(
        (-2.0, -1.0), description="initial MAP velocities uniform on this square [m/s]"
    )
    kmeans_iters: Int = Field(1, ge=1, description="Lloyd iterations per centre update [1]")

    # --- events and observation ----------------------------------------------
    failures: tuple[FailureEvent, ...] = Field((), description="MAP failure events")
    jamming: tuple[JammingEvent, ...] = Field((), description="radio jamming events")
    sample_period_s: Real = Field(0.1, gt=0.0, description="metrics sampling period [s]")
    window_s: Real = Field(5.0, gt=0.0, description="resilience averaging window [s]")
    wire_float32: Bool = Field(
        False, description="kernel rounds every MAVLink-carried quantity to float32"
    )

    # --- co-simulation (vehicles, radio, ground station) ---------------------
    vehicle_model: Literal["ideal", "autopilot"] = Field(
        "autopilot", description="vehicle dynamics model"
    )
    radio_model: Literal["bump", "ideal", "range", "gilbert-elliott"] = Field(
        "bump", description="D2D loss model between MAPs"
    )
    telemetry_hz: Real = Field(100.0, gt=0.0, description="LOCAL_POSITION_NED rate [Hz]")
    beacon_period_s: Real = Field(0.1, gt=0.0, description="MAP beacon period [s]")
    centroid_period_s: Real = Field(0.1, gt=0.0, description="ground-station centre period [s]")
    neighbor_timeout_s: Real = Field(0.5, gt=0.0, description="neighbour entry lifetime [s]")
    latency_s: Real = Field(0.002, ge=0.0, description="fixed D2D latency [s]")
    bitrate_bps: Real = Field(
        1.0e6,
        gt=0.0,
        allow_inf_nan=True,  # the one key where inf has a meaning
        description="D2D bitrate for airtime; inf for no airtime [bit/s]",
    )
    control_period_s: Real | None = Field(
        None, gt=0.0, description="controller tick and setpoint period; default ts [s]"
    )
    bit_error_rate: Real = Field(
        0.0, ge=0.0, lt=1.0, description="independent bit flips on delivered D2D frames [1]"
    )
    ge_p_good_bad: Real = Field(
        0.05, ge=0.0, le=1.0, description="Gilbert-Elliott: P(good → bad) per packet [1]"
    )
    ge_p_bad_good: Real = Field(
        0.3, ge=0.0, le=1.0, description="Gilbert-Elliott: P(bad → good) per packet [1]"
    )
    ge_bad_pdr: Real = Field(
        0.0, ge=0.0, le=1.0, description="Gilbert-Elliott: delivery probability when bad [1]"
    )
    fuzz_fraction: Real = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="cosim: fraction of frames damaged on the way into each receiver "
        "(random bytes, cut, bad CRC, wrong length or target) [1]",
    )
    ground_link: Literal["ideal", "lossy"] = Field(
        "ideal", description="ground station → MAPs link for the cluster centres"
    )
    ground_pdr: Real = Field(
        0.9, ge=0.0, le=1.0, description="delivery probability of the lossy ground link [1]"
    )
    centers: Literal["ground", "consensus"] = Field(
        "ground",
        description="who gives the MAPs the cluster centres: the ground station, or the "
        "MAPs themselves by consensus over the D2D radio (no ground station)",
    )
    ground_outage: Real | None = Field(
        None,
        ge=0.0,
        description="time at which the ground station and its link die; the MAPs keep the "
        "last centres they heard (no effect with centers = consensus) [s]",
    )
    consensus_epoch_s: Real = Field(
        5.0,
        gt=0.0,
        description="consensus: the MAPs agree on new centres and restart their statistics "
        "from what they serve now this often (a shared clock) [s]",
    )
    autopilot_kp: Real = Field(4.0, ge=0.0, description="autopilot position gain [1/s²]")
    autopilot_kv: Real = Field(4.0, ge=0.0, description="autopilot velocity gain [1/s]")
    autopilot_tau_s: Real = Field(
        0.05, ge=0.0, description="autopilot first-order acceleration response time [s]"
    )
    max_speed_mps: Real = Field(20.0, gt=0.0, description="autopilot horizontal speed limit [m/s]")
    max_accel_mps2: Real = Field(
        15.0, gt=0.0, description="autopilot horizontal acceleration limit [m/s²]"
    )
    gust_std_mps2: Real = Field(
        0.0, ge=0.0, description="autopilot gust noise (white acceleration) std [m/s²]"
    )

    # --- vehicles as MAVLink clients see them (`cosim serve`) ----------------
    companions: Bool = Field(
        True, description="MAP controllers fly the vehicles (false: they wait for clients)"
    )
    vehicle_start: Literal["offboard", "ground"] = Field(
        "offboard", description="airborne at h, armed, OFFBOARD; or on the ground, disarmed"
    )
    home_lat_deg: Real = Field(
        47.397742, ge=-90.0, le=90.0, description="latitude of the local origin [deg]"
    )
    home_lon_deg: Real = Field(
        8.545594, ge=-180.0, le=180.0, description="longitude of the local origin [deg]"
    )
    home_alt_m: Real = Field(488.0, description="altitude (AMSL) of the local origin [m]")
    offboard_loss_s: Real = Field(
        1.0, gt=0.0, description="offboard setpoint silence before hold (PX4 COM_OF_LOSS_T) [s]"
    )

    @model_validator(mode="after")
    def _consistent(self) -> Params:
        if self.d >= self.r:
            raise ValueError(_bad("d", self.d, f"must be < r = {self.r}"))
        if len(self.msd_vars_m2) != len(self.msd_means_m):
            raise ValueError(
                _bad("msd_vars_m2", self.msd_vars_m2, "needs one entry per msd_means_m entry")
            )
        if len(self.group_goals_m) != len(self.msd_means_m):
            raise ValueError(
                _bad("group_goals_m", self.group_goals_m, "needs one entry per msd_means_m entry")
            )
        if any(v <= 0 for cov in self.msd_vars_m2 for v in cov):
            raise ValueError(_bad("msd_vars_m2", self.msd_vars_m2, "variances must be > 0"))
        for name in ("init_pos_box_m", "init_vel_box_mps"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(_bad(name, (lo, hi), "must be (low, high) with low ≤ high"))
        periods = {
            "ts": self.ts,
            "sample_period_s": self.sample_period_s,
            "beacon_period_s": self.beacon_period_s,
            "centroid_period_s": self.centroid_period_s,
            "telemetry_hz": 1.0 / self.telemetry_hz,
            "control_period_s": self.control_s,
        }
        for name, period in periods.items():  # the co-simulation clock ticks in µs
            if round(period * 1e6) < 1:
                value = getattr(self, name)
                raise ValueError(_bad(name, value, "gives a period below 1 µs, the clock's tick"))
        steps = self.duration_s / self.ts
        if not math.isfinite(steps) or steps > 1e8:
            raise ValueError(
                _bad("duration_s", self.duration_s, f"gives {steps:g} steps of ts; at most 1e8")
            )
        self._times_fit_the_clock()
        self._consensus_fits()
        if not all(map(math.isfinite, (*self.sigma_consts, self.r * self.r))):
            raise ValueError(_bad("r", self.r, f"r² or ε·r² (eps = {self.eps:g}) overflows"))
        return self

    def _consensus_fits(self) -> None:
        """Consensus: the statistics of k clusters and the epoch ride in the beacon."""
        if self.centers != "consensus":
            return
        if CONSENSUS_FIRST + 1 + 3 * self.k > DEBUG_FLOATS:
            most = (DEBUG_FLOATS - CONSENSUS_FIRST - 1) // 3
            raise ValueError(
                _bad(
                    "k",
                    self.k,
                    f"at most {most} with centers = 'consensus' "
                    f"(a beacon carries 6 + 3k of {DEBUG_FLOATS} floats)",
                )
            )
        if self.consensus_epoch_s < self.beacon_period_s:
            raise ValueError(
                _bad(
                    "consensus_epoch_s",
                    self.consensus_epoch_s,
                    f"must be ≥ beacon_period_s = {self.beacon_period_s:g}",
                )
            )

    def _times_fit_the_clock(self) -> None:
        """Every time ≤ MAX_TIME_S, and a frame's airtime too (the clock counts int64 µs)."""
        times = {key: getattr(self, key) for key in TIME_KEYS}
        times |= {f"failures.{k}.t_s": e.t_s for k, e in enumerate(self.failures)}
        for k, e in enumerate(self.jamming):
            times |= {f"jamming.{k}.t_start_s": e.t_start_s, f"jamming.{k}.t_end_s": e.t_end_s}
        for key, value in times.items():
            if value is not None and value > MAX_TIME_S:
                raise ValueError(_bad(key, value, "at most 1e9 s (the clock counts int64 µs)"))
        if MAX_FRAME_BITS / self.bitrate_bps > MAX_TIME_S:
            raise ValueError(_bad("bitrate_bps", self.bitrate_bps, "a frame's airtime > 1e9 s"))

    def model_copy(self, *, update: dict[str, Any] | None = None, deep: bool = False) -> Params:
        """A copy with `update` applied, validated like any other Params (pydantic's own
        copy skips validation and would keep the cached `law` and `law_record`)."""
        if not update:
            return self
        return type(self)(**{**{k: getattr(self, k) for k in type(self).model_fields}, **update})

    @cached_property
    def sigma_consts(self) -> tuple[float, float, float]:
        """(‖r‖_σ, ‖d‖_σ, ‖N_max‖_σ): the σ-norms the control law divides by."""
        e = self.eps
        return tuple(
            float((math.sqrt(1.0 + e * x * x) - 1.0) / e) for x in (self.r, self.d, self.n_max)
        )

    @cached_property
    def law(self) -> LawConstants:
        """The control law's constants, named (compiled code takes them as `law_record`)."""
        r_sigma, d_sigma, nmax_sigma = self.sigma_consts
        return LawConstants(
            eps=float(self.eps),
            r_sigma=r_sigma,
            d_sigma=d_sigma,
            gamma=float(self.gamma),
            a=float(self.a),
            b=float(self.b),
            n_max=float(self.n_max),
            nmax_sigma=nmax_sigma,
            repulsive=self.pair_force == "repulsive",
            r2=float(self.r * self.r),
            c1=float(self.c1),
            c2=float(self.c2),
        )

    @cached_property
    def law_record(self):
        """`law` as the one-row structured array the compiled loops take (`core.jit.record`)."""
        from cosim.core.jit import record  # numba only when compiled code runs

        return record(self.law)

    @property
    def control_s(self) -> float:
        """Controller tick period (defaults to the integration step)."""
        return self.control_period_s if self.control_period_s is not None else self.ts

    @property
    def n_steps(self) -> int:
        """Number of integration steps of the run."""
        return round(self.duration_s / self.ts)

    @property
    def sample_every(self) -> int:
        """Steps between two metric samples (at least 1)."""
        return max(1, round(self.sample_period_s / self.ts))
