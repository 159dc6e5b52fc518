"""The responses the runner relies on, as scripts both PX4 and the stand-in can fly, and the
figures that compare them.

A *manoeuvre* is a short script of commands at fixed times (take off, a velocity step, hold at
speed, land, ...). ``flight/record_px4.py`` flies each one on a real PX4 SIH instance through
MAVSDK and writes what the runner would have seen (20 Hz) to ``tests/data/px4/<name>.csv``;
:func:`simulate` flies the same scripts on the stand-in's :class:`~sitl._model.VehicleModel` in
simulated time and returns the same records. :func:`figures` turns either into the same
summary (settling times, overshoot, sway statistics, ...), which
``tests/sitl/test_calibration.py`` compares.

``python -m sitl.calibration [DIR]`` prints the recorded figures beside the stand-in's.
"""

from __future__ import annotations

import csv
import io
import json
import math
import statistics
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sitl._model import Geodetic, LandedState, NoiseSpec, VehicleModel
from sitl._modes import FlightMode

SAMPLE_HZ = 20.0
"""The rate at which both sides are sampled (the runner's default control rate)."""
TAKEOFF_ALT_M = 3.0
STEP_MPS = 1.0
POINT_MPS = 0.5
HOVER_S = 30.0
DATA_DIR = Path(__file__).resolve().parent.parent / "tests" / "data" / "px4"
HOME = Geodetic(47.397742, 8.545594, 488.0)
"""PX4's default SIH home; the recordings are made there."""

# -- the scripts ------------------------------------------------------------------------------
#
# Each is a list of (t, command, argument), t in seconds from the manoeuvre's start. Commands:
# "arm_takeoff" (set_takeoff_altitude + arm + takeoff), "offboard" (start offboard with a zero
# velocity stream first, as MavsdkVehicle does), "vel" (velocity NED setpoint, sent at 20 Hz
# from then on), "pv" (a position-velocity setpoint: a point moving at this velocity from
# where the last "pv" left it, the first from the estimate where it is given, sent with the
# velocity as feed-forward at 20 Hz: how the runner flies), "hold" (offboard.stop(), i.e.
# HOLD), "land", "end".

Script = list[tuple[float, str, tuple[float, float, float] | None]]

MANOEUVRES: dict[str, Script] = {
    # On the ground, disarmed, ready: the estimate against the truth.
    "ground": [(0.0, "wait", None), (10.0, "end", None)],
    # Take off to 3 m and keep holding (PX4 switches to HOLD by itself).
    "takeoff": [(0.0, "arm_takeoff", None), (15.0, "end", None)],
    # Hover in HOLD: the sway.
    "hover": [(0.0, "wait", None), (HOVER_S, "end", None)],
    # Offboard velocity step 0 -> 1 m/s north, then 1 -> 0.
    "velocity_step": [
        (0.0, "offboard", None),
        (2.0, "vel", (STEP_MPS, 0.0, 0.0)),
        (10.0, "vel", (0.0, 0.0, 0.0)),
        (18.0, "end", None),
    ],
    # North at 1 m/s, then east at 1 m/s (a 90 degree turn), then stop.
    "direction_change": [
        (0.0, "vel", (STEP_MPS, 0.0, 0.0)),
        (6.0, "vel", (0.0, STEP_MPS, 0.0)),
        (14.0, "vel", (0.0, 0.0, 0.0)),
        (18.0, "end", None),
    ],
    # South at 1 m/s, then HOLD (offboard.stop()) while moving.
    "hold_at_speed": [
        (0.0, "vel", (-STEP_MPS, 0.0, 0.0)),
        (6.0, "hold", None),
        (18.0, "end", None),
    ],
    # A moving point with its velocity as feed-forward (the runner's flight since the closed
    # loop on PX4): 0.5 m/s north for 8 s, then the point stays; then HOLD.
    "point_line": [
        (0.0, "offboard", None),
        (2.0, "pv", (POINT_MPS, 0.0, 0.0)),
        (10.0, "pv", (0.0, 0.0, 0.0)),
        (16.0, "hold", None),
        (20.0, "end", None),
    ],
    # Land from HOLD, until disarmed and some.
    "land": [(0.0, "land", None), (20.0, "end", None)],
    # On the ground after landing, disarmed.
    "ground_after": [(0.0, "wait", None), (10.0, "end", None)],
}
ORDER = list(MANOEUVRES)


class MovingPoint:
    """The point of the "pv" command: where it is at time ``t`` (NED), for both sides."""

    def __init__(self) -> None:
        self.anchor: tuple[float, float, float] | None = None
        self.velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.since = 0.0

    def command(self, velocity: tuple[float, float, float], t: float,
                here: tuple[float, float, float]) -> None:  # fmt: skip
        self.anchor = here if self.anchor is None else self.at(t)
        self.velocity, self.since = velocity, t

    def at(self, t: float) -> tuple[float, float, float]:
        assert self.anchor is not None
        a, v, dt = self.anchor, self.velocity, t - self.since
        return (a[0] + v[0] * dt, a[1] + v[1] * dt, a[2] + v[2] * dt)


def event_time(script: Script, index: int) -> float:
    return script[index][0]


# -- records ----------------------------------------------------------------------------------

COLUMNS = [
    "t", "cmd", "sp_n", "sp_e", "sp_d", "mode", "landed", "armed",
    "n", "e", "d", "vn", "ve", "vd",  # the estimate, LOCAL_POSITION_NED (as the runner reads it)
    "gn", "ge", "gd",  # the estimate's GLOBAL_POSITION_INT, as NED about HOME
    "tn", "te", "td", "tvn", "tve", "tvd",  # the truth (SIH's HIL_STATE_QUATERNION) about HOME
]  # fmt: skip


@dataclass
class Record:
    """One sample: what the runner saw, and the truth where known (NaN where not)."""

    t: float
    cmd: str
    sp: tuple[float, float, float]
    mode: str
    landed: str
    armed: bool
    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    gpos: tuple[float, float, float]
    truth: tuple[float, float, float]
    tvel: tuple[float, float, float]

    def row(self) -> list[str]:
        def f(x: float) -> str:
            return "" if not math.isfinite(x) else f"{x:.3f}".rstrip("0").rstrip(".")

        return [
            f(self.t), self.cmd, *map(f, self.sp), self.mode, self.landed, str(int(self.armed)),
            *map(f, self.pos), *map(f, self.vel), *map(f, self.gpos),
            *map(f, self.truth), *map(f, self.tvel),
        ]  # fmt: skip


@dataclass
class Recording:
    name: str
    header: dict[str, Any]
    records: list[Record] = field(default_factory=list)

    def events(self) -> list[tuple[float, str]]:
        """(t, command) as actually given (the header's, else the script's)."""
        raw = self.header.get("events")
        if raw is None:
            return [(t, c) for t, c, _ in MANOEUVRES[self.name]]
        return [(float(t), str(c)) for t, c in raw]

    def write(self, path: Path) -> None:
        buf = io.StringIO()
        buf.write("# " + json.dumps(self.header, sort_keys=True) + "\n")
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(COLUMNS)
        for r in self.records:
            w.writerow(r.row())
        path.write_text(buf.getvalue())

    @classmethod
    def read(cls, path: Path) -> Recording:
        lines = path.read_text().splitlines()
        if not lines or not lines[0].startswith("# "):
            raise ValueError(f"{path}: no '# {{...}}' header line")
        header = json.loads(lines[0][2:])
        rows = list(csv.DictReader(lines[1:]))

        def f(row: dict[str, str], key: str) -> float:
            v = row[key]
            return float(v) if v != "" else math.nan

        def v3(row: dict[str, str], *keys: str) -> tuple[float, float, float]:
            a, b, c = (f(row, k) for k in keys)
            return (a, b, c)

        records = [
            Record(
                t=f(r, "t"),
                cmd=r["cmd"],
                sp=v3(r, "sp_n", "sp_e", "sp_d"),
                mode=r["mode"],
                landed=r["landed"],
                armed=r["armed"] == "1",
                pos=v3(r, "n", "e", "d"),
                vel=v3(r, "vn", "ve", "vd"),
                gpos=v3(r, "gn", "ge", "gd"),
                truth=v3(r, "tn", "te", "td"),
                tvel=v3(r, "tvn", "tve", "tvd"),
            )  # fmt: skip
            for r in rows
        ]
        return cls(str(header.get("manoeuvre", path.stem)), header, records)


def load(directory: Path = DATA_DIR) -> dict[str, Recording]:
    return {name: Recording.read(directory / f"{name}.csv") for name in ORDER}


# -- geodesy (the same linearisation as the model's) ------------------------------------------


def geodetic_to_ned(lat: float, lon: float, alt: float, ref: Geodetic = HOME) -> tuple[float, ...]:
    model = _reference_model(ref)
    return (
        math.radians(lat - ref.lat_deg) * model._r_north,
        math.radians(lon - ref.lon_deg) * model._r_east,
        ref.alt_amsl_m - alt,
    )


_REF_MODELS: dict[Geodetic, VehicleModel] = {}


def _reference_model(ref: Geodetic) -> VehicleModel:
    if ref not in _REF_MODELS:
        _REF_MODELS[ref] = VehicleModel(1, ref, noise=NoiseSpec.off())
    return _REF_MODELS[ref]


# -- the stand-in, flown through the same scripts ---------------------------------------------


def simulate(  # noqa: C901 - one branch per script command, as in the recorder
    seed: int = 0, noise: NoiseSpec | None = None, **model_kw: Any
) -> dict[str, Recording]:
    """Fly every manoeuvre, in order, on one stand-in vehicle in simulated time (20 ms steps,
    setpoints at 20 Hz as MAVSDK resends them, sampled at 20 Hz)."""
    m = VehicleModel(1, HOME, noise=noise, seed=seed, **model_kw)
    m.params.set("MIS_TAKEOFF_ALT", TAKEOFF_ALT_M)
    dt = 1.0 / SAMPLE_HZ
    while not m.ready:
        m.step(dt)
    out: dict[str, Recording] = {}
    velocity: tuple[float, float, float] | None = None
    point: MovingPoint | None = None
    for name in ORDER:
        script = MANOEUVRES[name]
        rec = Recording(name, {"manoeuvre": name, "source": "stand-in", "seed": seed})
        t0 = m.time
        cmd = "wait"
        for t_at, what, arg in script:
            while m.time - t0 < t_at - 1e-9:
                if velocity is not None:
                    m.offer_setpoint(None if point is None else point.at(m.time), velocity, None)
                rec.records.append(_model_record(m, m.time - t0, cmd, velocity))
                m.step(dt)
            if what == "end":
                break
            cmd = what
            if what == "arm_takeoff":
                m.arm()
                m.takeoff()
            elif what == "offboard":
                velocity = (0.0, 0.0, 0.0)
                warm = m.time + 0.3
                while m.time < warm - 1e-9:
                    m.offer_setpoint(None, velocity, None)
                    rec.records.append(_model_record(m, m.time - t0, cmd, velocity))
                    m.step(dt)
                m.set_mode(FlightMode.OFFBOARD)
            elif what == "vel":
                velocity = arg
            elif what == "pv":
                assert arg is not None
                if point is None:
                    point = MovingPoint()
                point.command(arg, m.time, m.estimated_ned()[0].tup())
                velocity = arg
            elif what in ("hold", "land"):
                velocity, point = None, None
                m.set_mode(FlightMode.HOLD) if what == "hold" else m.land()
        out[name] = rec
    return out


def _model_record(
    m: VehicleModel, t: float, cmd: str, sp: tuple[float, float, float] | None
) -> Record:
    pos, vel = m.estimated_ned()
    tpos, tvel = m.true_ned()
    nan3 = (math.nan, math.nan, math.nan)
    landed = {
        LandedState.ON_GROUND: "ON_GROUND",
        LandedState.IN_AIR: "IN_AIR",
        LandedState.TAKEOFF: "TAKING_OFF",
        LandedState.LANDING: "LANDING",
    }.get(m.landed_state, "UNKNOWN")
    return Record(
        t, cmd, sp if sp is not None else nan3, m.mode.value, landed, m.armed,
        pos.tup(), vel.tup(), pos.tup(), tpos.tup(), tvel.tup(),
    )  # fmt: skip


# -- figures ----------------------------------------------------------------------------------


def _pct(xs: Sequence[float], q: float) -> float:
    xs = sorted(x for x in xs if math.isfinite(x))
    if not xs:
        return math.nan
    k = (len(xs) - 1) * q
    lo, hi = math.floor(k), math.ceil(k)
    return xs[lo] + (xs[hi] - xs[lo]) * (k - lo)


def _smooth(xs: Sequence[float], n: int = 5) -> list[float]:
    """Centred moving average over n samples (0.25 s at 20 Hz): a settle test on the raw
    estimate would be decided by its noise, not by the response."""
    h = n // 2
    out = []
    for i in range(len(xs)):
        w = [x for x in xs[max(0, i - h) : i + h + 1] if math.isfinite(x)]
        out.append(sum(w) / len(w) if w else math.nan)
    return out


def _settle_time(ts: Sequence[float], err: Sequence[float], t0: float, limit: float) -> float:
    """Seconds after t0 until err stays below limit for the rest of the window."""
    last_bad = t0
    for t, e in zip(ts, err, strict=True):
        if t >= t0 and not e < limit:
            last_bad = t
    return last_bad - t0


def _window(rec: Recording, t0: float, t1: float) -> list[Record]:
    return [r for r in rec.records if t0 <= r.t < t1]


def _hdist(a: Sequence[float], b: Sequence[float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def figures(recs: dict[str, Recording]) -> dict[str, float]:
    """The summary the calibration test compares (metres, seconds, m/s)."""
    fig: dict[str, float] = {}

    # Hover: the estimate's sway about its own mean over the HOLD window.
    hover = recs["hover"].records
    mn = statistics.fmean(r.pos[0] for r in hover)
    me = statistics.fmean(r.pos[1] for r in hover)
    md = statistics.fmean(r.pos[2] for r in hover)
    horiz = [math.hypot(r.pos[0] - mn, r.pos[1] - me) for r in hover]
    fig["hover_sway_median_m"] = statistics.median(horiz)
    fig["hover_sway_p95_m"] = _pct(horiz, 0.95)
    fig["hover_sway_max_m"] = max(horiz)
    fig["hover_sway_vertical_p95_m"] = _pct([abs(r.pos[2] - md) for r in hover], 0.95)
    speeds = [math.hypot(r.vel[0], r.vel[1]) for r in hover]
    fig["hover_velocity_median_mps"] = statistics.median(speeds)
    fig["hover_velocity_p95_mps"] = _pct(speeds, 0.95)
    fig["hover_velocity_max_mps"] = max(speeds)
    # How slow the sway is: the lag (s) at which the horizontal position's autocorrelation
    # first falls below 0.5.
    fig["hover_sway_correlation_s"] = _half_correlation_lag(hover, mn, me)
    truth_err = [math.dist(r.gpos, r.truth) for r in hover if math.isfinite(r.truth[0] + r.gpos[0])]
    if truth_err:
        fig["hover_estimate_error_p95_m"] = _pct(truth_err, 0.95)

    if "point_line" in recs:
        fig.update(_point_line_figures(recs["point_line"]))

    # Velocity step 0 -> 1 m/s north, then 1 -> 0. PX4 SIH's velocity estimate levels off
    # below the setpoint (its plateau), so the rise is timed to 90 % of that plateau.
    rec = recs["velocity_step"]
    ev = rec.events()
    t_up, t_stop, t_end = ev[1][0], ev[2][0], ev[3][0]
    ts = [r.t for r in rec.records]
    vn = _smooth([r.vel[0] for r in rec.records])
    plateau = statistics.fmean(v for t, v in zip(ts, vn, strict=True) if t_stop - 2.0 <= t < t_stop)
    fig["velocity_step_plateau_mps"] = plateau
    fig["velocity_step_rise_s"] = next(
        (t - t_up for t, v in zip(ts, vn, strict=True) if t >= t_up and v >= 0.9 * plateau),
        math.inf,
    )
    fig["velocity_step_overshoot_frac"] = max(
        0.0, max(v for t, v in zip(ts, vn, strict=True) if t_up <= t < t_stop) / plateau - 1.0
    )
    speed = _smooth([math.hypot(r.vel[0], r.vel[1]) for r in rec.records])
    win = [(t, s) for t, s in zip(ts, speed, strict=True) if t < t_end]
    # Settled below 0.3 m/s: PX4 keeps creeping at ~0.15 m/s for seconds after the stop
    # (velocity_stop_creep_mps), so a threshold nearer zero would time the creep's noise.
    fig["velocity_stop_settle_s"] = _settle_time(
        [t for t, _ in win], [s for _, s in win], t_stop, 0.3
    )
    at_stop = _at(rec, t_stop).pos
    brake = _window(rec, t_stop, t_stop + 3.0)
    fig["velocity_stop_overshoot_m"] = max(r.pos[0] - at_stop[0] for r in brake)
    after = _window(rec, t_stop + 3.0, t_end)
    fig["velocity_stop_creep_mps"] = _hdist(after[-1].pos, after[0].pos) / max(
        after[-1].t - after[0].t, 1e-6
    )

    # Direction change: north at 1 m/s, then east: settled once the smoothed north velocity
    # stays under 0.3 m/s (PX4 creeps on north at ~0.15 m/s) and the east one over 0.6 m/s.
    rec = recs["direction_change"]
    ev = rec.events()
    t_turn, t_stop = ev[1][0], ev[2][0]
    leg = [r for r in rec.records if r.t < t_stop]
    sn, se = _smooth([r.vel[0] for r in leg]), _smooth([r.vel[1] for r in leg])
    ok = [0.0 if (abs(a) < 0.3 and b > 0.6) else 1.0 for a, b in zip(sn, se, strict=True)]
    fig["direction_change_settle_s"] = _settle_time([r.t for r in leg], ok, t_turn, 0.5)
    # How far the vehicle carries on north after the turn.
    at_turn = _at(rec, t_turn).pos
    fig["direction_change_overshoot_m"] = max(
        r.pos[0] - at_turn[0] for r in _window(rec, t_turn, t_stop)
    )

    # Offboard at 1 m/s south, then HOLD.
    rec = recs["hold_at_speed"]
    ev = rec.events()
    t_hold, t_end = ev[1][0], ev[2][0]
    at_hold = _at(rec, t_hold).pos
    after = _window(rec, t_hold, t_end)
    tail = [r for r in after if r.t >= t_end - 4.0]
    settled = (statistics.fmean(r.pos[0] for r in tail), statistics.fmean(r.pos[1] for r in tail))
    fig["hold_at_speed_stop_distance_m"] = _hdist(settled, at_hold)
    fig["hold_at_speed_overshoot_m"] = max(at_hold[0] - r.pos[0] for r in after)
    hold_speed = _smooth([math.hypot(r.vel[0], r.vel[1]) for r in after])
    fig["hold_at_speed_settle_s"] = _settle_time([r.t for r in after], hold_speed, t_hold, 0.2)
    fig["hold_at_speed_mode_s"] = next((r.t - t_hold for r in after if r.mode == "HOLD"), math.inf)

    # Takeoff to 3 m.
    rec = recs["takeoff"]
    heights = [-r.pos[2] for r in rec.records]
    ts = [r.t for r in rec.records]
    # Climb rate between 20 % and 80 % of the height.
    t20 = next(t for t, h in zip(ts, heights, strict=True) if h >= 0.2 * TAKEOFF_ALT_M)
    t80 = next(t for t, h in zip(ts, heights, strict=True) if h >= 0.8 * TAKEOFF_ALT_M)
    fig["takeoff_climb_mps"] = 0.6 * TAKEOFF_ALT_M / max(t80 - t20, 1e-6)
    fig["takeoff_start_s"] = next(t for t, h in zip(ts, heights, strict=True) if h >= 0.1)
    fig["takeoff_reach_s"] = next(  # to 80 %: PX4 ends ~0.25 m short on its estimate
        (t for t, h in zip(ts, heights, strict=True) if h >= 0.8 * TAKEOFF_ALT_M), math.inf
    )
    fig["takeoff_reach_90_s"] = next(
        (t for t, h in zip(ts, heights, strict=True) if h >= 0.9 * TAKEOFF_ALT_M), math.inf
    )
    fig["takeoff_overshoot_m"] = max(heights) - TAKEOFF_ALT_M
    tail_h = [h for t, h in zip(ts, heights, strict=True) if t >= ts[-1] - 3.0]
    fig["takeoff_final_error_m"] = abs(statistics.fmean(tail_h) - TAKEOFF_ALT_M)
    fig["takeoff_hold_mode_s"] = next(
        (r.t for r in rec.records if r.t > 1.0 and r.mode == "HOLD"), math.inf
    )

    # Land.
    rec = recs["land"]
    heights = [-r.pos[2] for r in rec.records]
    ts = [r.t for r in rec.records]
    start_h = heights[0]
    t_hi = next(t for t, h in zip(ts, heights, strict=True) if h <= start_h - 0.5)
    t_lo = next(t for t, h in zip(ts, heights, strict=True) if h <= 1.0)
    fig["land_descent_mps"] = (start_h - 1.5) / max(t_lo - t_hi, 1e-6)
    t_ground = next((r.t for r in rec.records if r.landed == "ON_GROUND"), math.inf)
    t_disarm = next((r.t for r in rec.records if not r.armed), math.inf)
    fig["land_detect_s"] = t_ground
    ground_d = rec.records[-1].truth[2]
    if math.isfinite(ground_d):
        t_touch = next(r.t for r in rec.records if r.truth[2] >= ground_d - 0.03)
        fig["land_touchdown_s"] = t_touch
        fig["land_detect_after_touchdown_s"] = t_ground - t_touch
        fig["land_touchdown_estimate_height_m"] = -_at(rec, t_touch).pos[2]
    fig["land_to_disarm_s"] = t_disarm - t_ground
    fig["land_total_s"] = t_disarm
    start = rec.records[0].pos
    final = (
        statistics.fmean(r.pos[0] for r in rec.records[-20:]),
        statistics.fmean(r.pos[1] for r in rec.records[-20:]),
    )
    fig["land_touchdown_drift_m"] = _hdist(final, start)
    tstart, tend = rec.records[0].truth, rec.records[-1].truth
    if math.isfinite(tstart[0] + tend[0]):
        fig["land_touchdown_drift_truth_m"] = _hdist(tend, tstart)

    # On the ground, disarmed: the estimate against the ground (its height should be 0).
    ground = recs["ground"].records + recs["ground_after"].records
    fig["ground_estimate_error_vertical_m"] = _pct([abs(r.pos[2]) for r in ground], 0.95)
    with_truth = [r for r in ground if math.isfinite(r.truth[0] + r.gpos[0])]
    if with_truth:
        fig["ground_estimate_error_horizontal_m"] = _pct(
            [_hdist(r.gpos, r.truth) for r in with_truth], 0.95
        )
        fig["ground_estimate_error_global_vertical_m"] = _pct(
            [abs(r.gpos[2] - r.truth[2]) for r in with_truth], 0.95
        )
    before = recs["ground"].records
    fig["ground_before_takeoff_height_m"] = abs(statistics.fmean(r.pos[2] for r in before))
    after = recs["ground_after"].records
    fig["ground_after_land_height_m"] = abs(statistics.fmean(r.pos[2] for r in after))
    return fig


def _point_line_figures(rec: Recording) -> dict[str, float]:
    """Following a point that moves at POINT_MPS with its velocity as feed-forward, and holding
    it once it stops: the estimate against the point (what PX4's loop regulates)."""
    ev = [t for t, c in rec.events() if c == "pv"]
    if len(ev) < 2:
        return {}
    t_go, t_stop = ev[0], ev[1]
    first = next(r for r in rec.records if r.t >= t_go)
    point = MovingPoint()
    point.command((POINT_MPS, 0.0, 0.0), t_go, first.pos)
    point.command((0.0, 0.0, 0.0), t_stop, first.pos)  # anchored at the first, moved on
    go = MovingPoint()
    go.command((POINT_MPS, 0.0, 0.0), t_go, first.pos)
    moving = _window(rec, t_go + 2.0, t_stop)
    follow = [_hdist(r.pos, go.at(r.t)) for r in moving]
    lag = [go.at(r.t)[0] - r.pos[0] for r in moving]
    end = point.at(t_stop + 10.0)
    t_end = next((t for t, c in rec.events() if c == "hold"), t_stop + 6.0)
    held = [_hdist(r.pos, end) for r in _window(rec, t_stop + 2.0, t_end)]
    return {
        "point_line_follow_median_m": statistics.median(follow),
        "point_line_follow_p95_m": _pct(follow, 0.95),
        "point_line_lag_median_m": statistics.median(lag),
        "point_line_hold_median_m": statistics.median(held),
        "point_line_hold_p95_m": _pct(held, 0.95),
    }


def _at(rec: Recording, t: float) -> Record:
    return min(rec.records, key=lambda r: abs(r.t - t))


def _half_correlation_lag(rs: Sequence[Record], mn: float, me: float) -> float:
    xs = [(r.pos[0] - mn, r.pos[1] - me) for r in rs]
    var = sum(a * a + b * b for a, b in xs)
    if var <= 0:
        return 0.0
    dt = (rs[-1].t - rs[0].t) / max(len(rs) - 1, 1)
    for lag in range(1, len(xs) // 2):
        c = sum(xs[i][0] * xs[i + lag][0] + xs[i][1] * xs[i + lag][1] for i in range(len(xs) - lag))
        if c / var * len(xs) / (len(xs) - lag) < 0.5:
            return lag * dt
    return len(xs) // 2 * dt


def table(rows: Iterable[tuple[str, float, float]]) -> str:
    lines = ["| figure | PX4 SIH (recorded) | stand-in |", "| --- | ---: | ---: |"]
    lines += [f"| `{k}` | {a:.2f} | {b:.2f} |" for k, a, b in rows]
    return "\n".join(lines)


def figures_file(recs: dict[str, Recording]) -> dict[str, Any]:
    """What ``figures.json`` holds: the figures of these recordings and where they came from."""
    header = recs[ORDER[0]].header
    figs = figures(recs)
    return {
        "made_by": "sitl.calibration.figures() over the recordings in this folder",
        "px4": header.get("px4"),
        "date": header.get("date"),
        "figures": {k: round(v, 3) if math.isfinite(v) else None for k, v in figs.items()},
    }


def write_figures(directory: Path = DATA_DIR) -> dict[str, Any]:
    content = figures_file(load(directory))
    (directory / "figures.json").write_text(json.dumps(content, indent=2) + "\n")
    return content


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sitl.calibration [--write] [DIR]``: the recorded figures beside the
    stand-in's (``--write``: first recompute DIR/figures.json from DIR's recordings)."""
    args = list(sys.argv[1:] if argv is None else argv)
    write = "--write" in args
    args = [a for a in args if a != "--write"]
    directory = Path(args[0]) if args else DATA_DIR
    if write:
        write_figures(directory)
    recorded = json.loads((directory / "figures.json").read_text())["figures"]
    mine = figures(simulate())
    print(
        table(
            (k, float(v) if v is not None else math.inf, mine.get(k, math.nan))
            for k, v in recorded.items()
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
