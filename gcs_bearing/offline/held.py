"""What the sampled loop holds: the formation error a mission keeps once it has formed.

The linear rule of :mod:`gcs_bearing.control.sampled` knows a zero-order hold and a
velocity lag, not the telemetry's age, the saturation, the lead, the integral term, the
loop's adaptation or the mission's fault and drift; a mission it accepts may still
limit-cycle at full speed on a slow vehicle. :func:`predict_held` flies the forming loop
the coordinator flies, offline, with the coordinator's own parts:

- every ``1/control.rate_hz`` s the fleet's telemetry (positions and ground velocities
  ``latency`` s old) goes through :class:`gcs_bearing.fleet.forming.MeasurePoints` (the
  sample's age extrapolated, the lead, with ``control.latency`` the command-replay
  predictor), :class:`gcs_bearing.fleet.sensor.BearingSensor` and the embedded
  controllers (:class:`gcs_bearing.control.controllers.EmbeddedControllers`);
- their commands are shaped by :class:`gcs_bearing.fleet.shaping.CommandShaping`: the
  stale-command rule, the loop gain of the chatter guard, the saturation to
  ``control.max_speed``, the integral term; PX4's velocity limits
  (:class:`gcs_bearing.fleet.limits.VelocityLimits`, its defaults) clip what is sent;
- what was flown, the telemetry velocity and ‖ξ‖ as the coordinator saw them are recorded
  and, once a second, :class:`gcs_bearing.fleet.adapt.LoopAdaptation` decides (the
  response identified, the lead and integral gain chosen under ``control.tuning: auto``,
  a follower that chatters at full speed has its gain cut), as after each tick's wire;
- each follower's velocity follows its setpoint plus its fault f_i(t) through a
  first-order lag of time constant ``lag`` (integrated exactly under the hold) and its
  position moves with that velocity plus the drift φ_i(p_i(t − τ)) (the mission's
  expressions and state delay, :meth:`gcs_bearing.offline.plant.Plant.forcing`); leaders
  hold their targets.

The telemetry's age ``latency`` is split as a real link splits it: up to one period of the
position stream the coordinator requests (:func:`gcs_bearing.fleet.daemon.telemetry_rate`;
a tick reads a sample between 0 and one period after it arrived) is the wait since the
sample arrived, which the coordinator sees and compensates; the rest is the link's one-way
delay, which it does not see (``control.latency: auto`` takes it from a round trip of twice
that), and a setpoint reaches its vehicle that much later too. The age is the same on
every tick (:func:`default_latency`: the mean one).

Deterministic: no noise, no clock; the same mission, lag and latency give the same numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs_bearing.control import formation
from gcs_bearing.control.controllers import EmbeddedControllers
from gcs_bearing.control.follower import BearingRows, make_controllers
from gcs_bearing.control.sampled import LAYER_LAWS
from gcs_bearing.fleet.forming import MeasurePoints
from gcs_bearing.fleet.limits import VelocityLimits
from gcs_bearing.fleet.sensor import BearingSensor
from gcs_bearing.fleet.shaping import CommandShaping
from gcs_bearing.fleet.views import FleetViews
from gcs_bearing.mavlink.frames import enu_to_ned, ned_to_enu
from gcs_bearing.mission import Mission
from gcs_bearing.offline.plant import Plant

__all__ = [
    "HELD_WINDOW",
    "LINK_LATENCY",
    "MAX_SATURATED_SHARE",
    "PX4_MULTICOPTER_LAG",
    "Fix",
    "HeldPrediction",
    "default_lag",
    "default_latency",
    "predict_held",
    "suggest_fix",
]

#: s: a PX4 multicopter's velocity response with PX4's default gains
#: (:mod:`vehicle_sim.multicopter`: ``MPC_XY_VEL_P_ACC`` 1.8, ``_I_ACC`` 0.4, ``_D_ACC`` 0.2,
#: 45° tilt, ``MC_ROLL_P`` 6.5) reaches 63 % of a velocity step in 0.648 s (11 % overshoot).
PX4_MULTICOPTER_LAG = 0.65
#: s: beyond half a period of the position stream, what a sample's age has by default (the
#: vehicle's own sampling, the link, the coordinator's event loop): a few ms on a local link.
LINK_LATENCY = 0.002

#: The held error is the median of ‖ξ‖ over this many last seconds, s.
HELD_WINDOW = 10.0
#: A loop with more of its follower-ticks at ``max_speed`` than this (held window) limit-cycles.
MAX_SATURATED_SHARE = 0.01
#: Above ``control.tolerance`` the held error may grow by this factor from the first to the
#: second half of the window and still be settling.
MAX_GROWTH = 1.25
#: Above ``control.tolerance``, a window whose ‖ξ‖ swings (95th minus 5th percentile) by
#: more than this share of its median is a limit cycle, saturated or not.
MAX_SWING = 0.5
#: Longest vehicle integration step, s (shorter steps within a tick when the rate is lower).
MAX_STEP = 0.02
#: ‖ξ‖ beyond which the prediction stops: the loop has diverged, m.
DIVERGED = 1.0e4


@dataclass(frozen=True, slots=True)
class HeldPrediction:
    """The sampled loop of one mission flown offline (:func:`predict_held`).

    ``held_error`` median ‖ξ‖ of the last :data:`HELD_WINDOW` s (m); ``saturated_share`` the
    share of follower-ticks of that window whose command was at ``max_speed``;
    ``growth`` the median ‖ξ‖ of the window's second half over its first half's, ``swing``
    its 95th minus 5th percentile (m), ``tolerance`` the mission's ``control.tolerance``;
    ``min_distance`` the smallest distance between two agents over the flight (m);
    ``lag``/``latency`` the vehicle response and bearing age flown (s); ``lead``/``integral``
    the lead (s) and k_I (1/s) the followers flew at the end (means over the followers);
    ``gain_cuts`` how many followers the coordinator's chatter guard found in a limit cycle
    at full speed and flew at a lower loop gain, ``loop_gain`` the lowest gain it left;
    ``stable``: the loop holds as tuned (finite, at most :data:`MAX_SATURATED_SHARE`
    saturated, no follower's gain cut, and, where the held error is above the tolerance,
    neither growing by :data:`MAX_GROWTH` nor swinging by :data:`MAX_SWING` of it). The held
    error is the one the coordinator keeps, its gain cuts included.
    """

    held_error: float
    saturated_share: float
    min_distance: float
    lag: float
    latency: float
    rate_hz: float
    stable: bool
    growth: float
    swing: float
    tolerance: float
    final_error: float
    lead: float
    integral: float
    until: float
    gain_cuts: int = 0
    loop_gain: float = 1.0

    @property
    def verdict(self) -> str:
        """Why the loop is judged unstable ('' when it is stable)."""
        if self.stable:
            return ""
        if not math.isfinite(self.held_error) or self.held_error >= DIVERGED:
            return "diverges"
        if self.saturated_share > MAX_SATURATED_SHARE:
            return "limit-cycles at max_speed"
        if self.gain_cuts:
            return "limit-cycles at max_speed until the chatter guard lowers its gain"
        if self.growth > MAX_GROWTH:
            return "does not settle"
        return "limit-cycles"

    def to_dict(self) -> dict[str, Any]:
        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {
            "held_error": num(self.held_error),
            "saturated_share": num(self.saturated_share),
            "min_distance": num(self.min_distance),
            "lag": self.lag,
            "latency": self.latency,
            "rate_hz": self.rate_hz,
            "stable": self.stable,
            "growth": num(self.growth),
            "swing": num(self.swing),
            "tolerance": self.tolerance,
            "final_error": num(self.final_error),
            "lead": self.lead,
            "integral": self.integral,
            "until": self.until,
            "gain_cuts": self.gain_cuts,
            "loop_gain": self.loop_gain,
            "verdict": self.verdict,
        }


def predict_held(
    mission: Mission, *, lag: float, latency: float, until: float = 60.0
) -> HeldPrediction:
    """Fly ``mission``'s forming loop offline for ``until`` s against vehicles whose velocity
    follows its setpoint with a first-order lag ``lag`` (s), the telemetry ``latency`` s old
    when a tick reads it.

    See the module's docstring for the model. Raises ValueError for a lag, latency or
    duration that is not a positive (latency: non-negative) number of seconds.
    """
    if not (math.isfinite(lag) and lag > 0):
        raise ValueError(f"lag must be a positive number of seconds, got {lag}")
    if not (math.isfinite(latency) and latency >= 0):
        raise ValueError(f"latency must be a non-negative number of seconds, got {latency}")
    if not (math.isfinite(until) and until > 0):
        raise ValueError(f"until must be a positive number of seconds, got {until}")
    from gcs_bearing.fleet.daemon import telemetry_rate  # the daemon's module is heavy

    ctl = mission.control
    rate = float(ctl.rate_hz)
    period = 1.0 / rate
    plant = Plant.for_mission(mission, law=None, gain=None, max_speed=None)
    geo = plant.geometry
    n_l, n_f, n, d = geo.n_leaders, geo.n_followers, geo.n, geo.d
    ids = [int(a) for a in geo.ids]

    # The coordinator's parts, wired as Coordinator wires them (fleet/sequence.py).
    shaping = CommandShaping(mission, ids, n_l, d, np.arange(n_f, dtype=np.intp))
    points = MeasurePoints(mission, ids, n_l)
    points.lead = shaping.adapt.lead  # one array: the tuning keeps it current
    sensor = BearingSensor(geo)
    bus = EmbeddedControllers(make_controllers(mission))
    limits = VelocityLimits(n_f)
    followers = np.arange(n_f, dtype=np.intp)
    stream = telemetry_rate(rate, n)
    points.plan_delivery(dict.fromkeys(ids, stream))  # what the daemon measures once a second
    wait = min(latency, 1.0 / stream)  # since the sample arrived: the coordinator sees it
    link = latency - wait  # the link's one-way delay: it does not (a round trip of twice it)

    # The vehicles are integrated in sub-steps of h within each tick; positions and ground
    # velocities are kept at every sub-step for the telemetry sample and φ(p(t − τ)).
    sub = max(1, math.ceil(period / MAX_STEP - 1e-9))
    h = period / sub
    ticks = max(2, math.ceil(until / period - 1e-9))
    steps = ticks * sub
    hist_p = np.empty((steps + 1, n_f, d))
    hist_v = np.zeros((steps + 1, n_f, d))
    x = np.array(geo.p0[n_l:], dtype=float)
    v = np.zeros((n_f, d))  # the airframes' velocities (setpoint-following part), m/s
    hist_p[0] = x
    tau = float(mission.simulation.delay)

    def at(t: float, hist: np.ndarray, k_now: int) -> np.ndarray:
        """A history's value at time t ≤ k_now·h, linearly interpolated (t < 0: the first)."""
        s = min(max(t / h, 0.0), float(k_now))
        k = math.floor(s)
        frac = s - k
        if frac <= 1e-9 or k >= k_now:
            return np.asarray(hist[k])
        return np.asarray(hist[k] + frac * (hist[k + 1] - hist[k]))

    # Forcing that does not depend on the state is evaluated for the whole flight at once.
    times = (np.arange(steps) * h)[:, None]
    zeros = np.zeros((1, n_f, d))
    fault = drift = None
    if plant.fault is None or not plant.fault.uses_position:
        fault = np.broadcast_to(plant.forcing(times, zeros, zeros, drift=False), (steps, n_f, d))
    if plant.drift is None or not plant.drift.uses_position:
        drift = np.broadcast_to(plant.forcing(times, zeros, zeros, fault=False), (steps, n_f, d))

    # The telemetry table the daemon would hold: every agent, ENU, leaders at their targets.
    enu_p = np.array(mission.to_enu(geo.p_star), dtype=float)
    enu_v = np.zeros((n, 3))
    connected = np.ones(n, dtype=bool)
    ones = np.ones(n)
    round_trip = np.full(n, 2.0 * link)
    modes: list[str | None] = ["OFFBOARD"] * n
    armed: list[bool | None] = [True] * n
    landed: list[bool | None] = [False] * n
    index = {a: k for k, a in enumerate(ids)}

    setpoints = np.zeros((ticks, n_f, d))  # what reached the vehicles, per tick sent
    xi = np.full(ticks, np.nan)
    saturated = np.zeros((ticks, n_f), dtype=bool)
    limit = float(ctl.max_speed) * (1.0 - 1e-6)
    p_star_f = geo.p_star[n_l:]
    xi_seen = math.nan  # the coordinator's ‖ξ‖ of the last tick (telemetry)
    k_step = 0
    last = ticks
    for k in range(ticks):
        now = k * period
        # What the links hold at this tick: each follower `latency` s ago.
        p_s = at(now - latency, hist_p, k_step)
        v_s = at(now - latency, hist_v, k_step)
        enu_p[n_l:, :d] = p_s
        enu_v[n_l:, :d] = v_s
        fleet = FleetViews(
            ids,
            connected=connected,
            position=enu_p,
            velocity=enu_v,
            received_at=np.full(n, now - wait),
            mode=modes,
            armed=armed,
            landed=landed,
            link_quality=ones,
            round_trip=round_trip,
            index=index,
        )
        positions = points(fleet, now)
        b = sensor.measure(positions.ahead, positions.stamp)
        beta = b.beta if b.all_valid else np.where(b.valid[:, None], b.beta, np.nan)
        bus.publish(BearingRows(beta, b.stamp, now, now))
        answer = bus.commands()
        sent = shaping.fly(answer.u, answer.stamp, now)
        shaping.record(sent, fleet.velocity[n_l:, :d], xi_seen)
        flown = np.zeros((n_f, 3))
        flown[:, :d] = sent
        points.record(now, flown)
        # The daemon's setpoint: PX4's velocity limits applied (a 2-D mission flies level).
        setpoints[k] = ned_to_enu(limits.clip(followers, enu_to_ned(flown)))[:, :d]
        saturated[k] = np.einsum("ij,ij->i", sent, sent) >= limit * limit
        xi_seen = float(formation.formation_error(p_s, p_star_f, 0)[0])
        shaping.decide()  # after the tick's wire, once a second
        # The vehicles until the next tick: setpoint j acts from t_j + link on.
        for _ in range(sub):
            s = k_step * h
            w_f = fault[k_step] if fault is not None else plant.forcing(s, x, x, drift=False)
            phi = (
                drift[k_step]
                if drift is not None
                else plant.forcing(s, x, at(s - tau, hist_p, k_step), fault=False)
            )
            start, end = s, s + h
            while end - start > 1e-12:
                j = math.floor((start - link) / period + 1e-9)
                stop = min(end, (j + 1) * period + link)
                w = (setpoints[j] if j >= 0 else 0.0) + w_f
                dt = stop - start
                decay = math.exp(-dt / lag)
                x = x + w * dt + (v - w) * (lag * (1.0 - decay)) + phi * dt
                v = w + (v - w) * decay
                start = stop
            k_step += 1
            hist_p[k_step] = x
            hist_v[k_step] = v + phi
        err = float(np.sqrt(((x - p_star_f) ** 2).sum()))
        xi[k] = err
        if not (math.isfinite(err) and err < DIVERGED):
            last = k + 1
            break

    flown_p = hist_p[sub : last * sub + 1 : sub]
    leaders = plant.leaders
    everyone = np.concatenate(
        [np.broadcast_to(leaders, (len(flown_p), *leaders.shape)), flown_p], 1
    )
    dmin = float(formation.min_distance(everyone).min()) if n > 1 else math.inf
    adapt = shaping.adapt
    gains = adapt.chatter.gain
    return _judge(
        xi[:last],
        saturated[:last],
        period,
        float(ctl.tolerance),
        complete=last == ticks,
        dmin=dmin,
        lag=lag,
        latency=latency,
        rate_hz=rate,
        lead=float(np.mean(adapt.lead[n_l:])) if n_f else 0.0,
        integral=float(np.mean(adapt.tuning.k_i)) if n_f else 0.0,
        gain_cuts=int((gains < 1.0).sum()),
        loop_gain=float(gains.min()) if n_f else 1.0,
        until=until,
    )


def _judge(
    xi: np.ndarray,
    saturated: np.ndarray,
    period: float,
    tolerance: float,
    *,
    complete: bool,
    dmin: float,
    lag: float,
    latency: float,
    rate_hz: float,
    lead: float,
    integral: float,
    gain_cuts: int,
    loop_gain: float,
    until: float,
) -> HeldPrediction:
    """The held error, saturation and verdict of a flown series (ticks ``(K,)``)."""
    window = max(2, min(len(xi), round(HELD_WINDOW / period)))
    held = xi[-window:]
    half = window // 2
    if not complete:
        held_error = share = growth = swing = math.inf
    else:
        held_error = float(np.median(held))
        share = float(saturated[-window:].mean())
        first = float(np.median(held[:half]))
        second = float(np.median(held[half:]))
        growth = second / first if first > 0 else 1.0
        low, high = np.percentile(held, [5.0, 95.0])
        swing = float(high - low)
    off = held_error > tolerance
    stable = (
        complete
        and math.isfinite(held_error)
        and share <= MAX_SATURATED_SHARE
        and gain_cuts == 0
        and not (off and (growth > MAX_GROWTH or swing > MAX_SWING * held_error))
    )
    return HeldPrediction(
        held_error=held_error,
        saturated_share=share,
        min_distance=dmin,
        lag=lag,
        latency=latency,
        rate_hz=rate_hz,
        stable=bool(stable),
        growth=growth,
        swing=swing,
        tolerance=tolerance,
        final_error=float(xi[-1]) if complete else math.inf,
        lead=lead,
        integral=integral,
        until=until,
        gain_cuts=gain_cuts,
        loop_gain=loop_gain,
    )


def default_lag(mission: Mission) -> tuple[float, str]:
    """The vehicle response ``check`` predicts for when ``--lag`` is not given: PX4's
    multicopter (:data:`PX4_MULTICOPTER_LAG`), unless the mission file names the vehicle it is
    tuned for in ``simulation.vehicle_model`` (``paper``: model (3)'s ``velocity_tau``).
    Returns the lag (s) and where it came from."""
    sim = mission.simulation
    if "vehicle_model" in sim.model_fields_set and sim.vehicle_model == "paper":
        return float(sim.velocity_tau), "simulation.vehicle_model paper, velocity_tau"
    if "vehicle_model" in sim.model_fields_set:
        return PX4_MULTICOPTER_LAG, "simulation.vehicle_model px4, PX4's default gains"
    return PX4_MULTICOPTER_LAG, "a PX4 multicopter with PX4's default gains"


def default_latency(mission: Mission) -> float:
    """The telemetry's age ``check`` predicts for when ``--latency`` is not given, s: half a
    period of the position stream the coordinator asks each vehicle for (a sample's age when
    a tick reads it, on average; :func:`gcs_bearing.fleet.daemon.telemetry_rate`, 100 Hz for
    case 3, 50 Hz for twelve vehicles at 50 Hz) plus :data:`LINK_LATENCY`."""
    from gcs_bearing.fleet.daemon import telemetry_rate

    rate = telemetry_rate(float(mission.control.rate_hz), len(mission.agents))
    return 0.5 / rate + LINK_LATENCY


@dataclass(frozen=True, slots=True)
class Fix:
    """One change that makes an unstable prediction hold within ``control.tolerance``: what
    to do (``change``, for a person), and what the loop then holds."""

    change: str
    prediction: HeldPrediction

    def __str__(self) -> str:
        return (
            f"{self.change} (predicted {self.prediction.held_error:.3g} m, "
            f"{100 * self.prediction.saturated_share:.0f} % saturated)"
        )


#: What :func:`suggest_fix` tries, each ladder from the mildest change to the strongest.
GAIN_FACTORS = (0.7, 0.5, 0.35, 0.25)
RATE_FACTORS = (1.5, 2.0, 3.0)
LAYER_FACTORS = (1.5, 2.0, 3.0)
#: The fastest control rate :func:`suggest_fix` proposes, Hz.
MAX_RATE_HZ = 250.0


def suggest_fix(mission: Mission, *, lag: float, latency: float, until: float = 60.0) -> list[Fix]:
    """What makes ``mission``'s loop hold within its tolerance, found by flying each change
    (:func:`predict_held`), one change at a time: the tuning's own choice of lead and
    integral where the mission sets them or turns the tuning off; the mildest cut of
    ``protocol.gain`` (:data:`GAIN_FACTORS`); the slowest faster ``control.rate_hz``
    (:data:`RATE_FACTORS`, at most :data:`MAX_RATE_HZ`; the bearings' age is kept); the
    thinnest wider boundary layer (:data:`LAYER_FACTORS`). Each ladder is tried from its
    mildest change and stops at the first that holds (neither gain nor layer is monotone:
    too soft a loop leaves the drift's error). Empty when nothing tried holds."""
    proto, ctl = mission.protocol, mission.control
    out: list[Fix] = []

    def mildest(ladder: list[tuple[str, Mission]]) -> None:
        for change, candidate in ladder:
            held = predict_held(candidate, lag=lag, latency=latency, until=until)
            if held.stable and held.held_error <= held.tolerance:
                out.append(Fix(change, held))
                return

    def with_protocol(**update: float) -> Mission:
        return mission.model_copy(update={"protocol": proto.model_copy(update=update)})

    def with_control(**update: Any) -> Mission:
        return mission.model_copy(update={"control": ctl.model_copy(update=update)})

    if ctl.lead is not None or ctl.integral is not None or ctl.tuning == "off":
        tuned = with_control(lead=None, integral=None, tuning="auto")
        unset = [f"control.{f}" for f in ("lead", "integral") if getattr(ctl, f) is not None]
        what = ([f"unset {' and '.join(unset)}"] if unset else []) + (
            ["set control.tuning: auto"] if ctl.tuning == "off" else []
        )
        mildest([(f"{', '.join(what)} (the tuning chooses lead and integral)", tuned)])
    gains = [f * float(proto.gain) for f in GAIN_FACTORS]
    mildest([(f"lower protocol.gain to {g:.3g}", with_protocol(gain=g)) for g in gains])
    rates = sorted({min(f * float(ctl.rate_hz), MAX_RATE_HZ) for f in RATE_FACTORS})
    mildest(
        [
            (f"raise control.rate_hz to {r:.3g}", with_control(rate_hz=r))
            for r in rates
            if r > float(ctl.rate_hz)
        ]
    )
    layer = LAYER_LAWS.get(proto.law)
    if layer is not None:
        widths = [f * float(getattr(proto, layer)) for f in LAYER_FACTORS]
        mildest(
            [(f"widen protocol.{layer} to {w:.3g}", with_protocol(**{layer: w})) for w in widths]
        )
    return out
