"""What ``gcs-bearing check`` says about a mission: the paper's conditions, our warnings.

Pure: a validated :class:`~gcs_bearing.mission.model.Mission` in, a frozen
:class:`CheckReport` out. The command line prints it (human or ``--json``).

- **Bounds** (:class:`gcs_bearing.control.formation.Bounds`): λ_min(B_ff), κ, c, S_0,
  the gain conditions (23) (law (9)) and (40) (laws (37)/(51)), the
  collision-free condition (39), ψ(ε) and the radius of Ω (Theorem 4).
- **Refusals** (exit 2 unless ``--force``): a bound R(t)/Q(t) that is negative
  or not finite somewhere on [0, horizon] (it stands for a norm), and, for the
  collision-free laws (37)/(51), initial positions that break (39).
- **Warnings**: the literal (9) is ill-posed; (23)/(40) not met (they are
  sufficient, not necessary); a boundary layer too thin for ``control.rate_hz``
  (:mod:`gcs_bearing.control.sampled`).
- **The held error** (``predict=True``, what ``check`` asks for; ``run`` does not): the
  sampled loop flown offline against a vehicle of a stated velocity lag and bearing age
  (:mod:`gcs_bearing.offline.held`). A loop the linear rule accepts but that is predicted
  to limit-cycle or not settle is refused, with the changes that were tried and hold; one
  the rule already calls too stiff keeps its warning, and the prediction is a warning too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs_bearing.control import formation, sampled
from gcs_bearing.control.tuning import PRIOR_LEAD
from gcs_bearing.mavlink.autopilots.px4 import VELOCITY_LIMIT_PARAMS, VELOCITY_LIMITS
from gcs_bearing.mission import Mission
from gcs_bearing.offline.held import (
    HELD_WINDOW,
    MAX_SATURATED_SHARE,
    Fix,
    HeldPrediction,
    default_lag,
    default_latency,
    predict_held,
    suggest_fix,
)

__all__ = [
    "COLLISION_FREE_LAWS",
    "GAIN_23_LAWS",
    "LITERAL_WARNING",
    "CheckReport",
    "Refusal",
    "bound_range",
    "check_mission",
]

#: Laws whose theorems (3, 4) need the collision-free start (39) and the gain (40).
COLLISION_FREE_LAWS = ("collision_free", "continuous")
#: Laws whose theorem (1) needs the gain (23).
GAIN_23_LAWS = ("fault_tolerant", "fault_tolerant_literal")
#: Default horizon over which a bound is checked, s.
DEFAULT_HORIZON = 60.0

LITERAL_WARNING = (
    "protocol.law: fault_tolerant_literal is (9) EXACTLY AS WRITTEN and it is ILL-POSED: "
    "R zeta/||zeta||^2 has size R/||zeta||, so whenever one edge's bearing error passes near "
    "zero a single step throws the agent tens of metres (no step size converges). "
    "Use law fault_tolerant (the delta-regularised (9)) for anything but a demonstration."
)


@dataclass(frozen=True, slots=True)
class Refusal:
    """A reason to refuse the mission: the field path and why."""

    field: str
    reason: str

    def __str__(self) -> str:
        return f"{self.field}: {self.reason}"


@dataclass(frozen=True, slots=True)
class CheckReport:
    """Everything ``check`` reports for one mission (and an optional law/gain override)."""

    mission: str
    law: str
    gain: float
    horizon: float
    bound_min: float
    bound_min_at: float
    bound_max: float
    bounds: formation.Bounds
    loop: sampled.SampledLoop
    warnings: tuple[str, ...]
    refusals: tuple[Refusal, ...]
    notes: tuple[str, ...] = ()
    prediction: HeldPrediction | None = None  # the held error (check_mission(predict=True))
    fixes: tuple[Fix, ...] = ()  # what holds instead, when the prediction does not
    lag_source: str = ""  # where the prediction's vehicle lag came from

    @property
    def kf_applies(self) -> bool:
        return self.law in GAIN_23_LAWS

    @property
    def gamma_applies(self) -> bool:
        return self.law in COLLISION_FREE_LAWS

    @property
    def kf_holds(self) -> bool:
        return self.gain > self.bounds.kf_required

    @property
    def gamma_holds(self) -> bool:
        return self.gain >= self.bounds.gamma_required

    @property
    def collision_free_holds(self) -> bool:
        return self.bounds.xi0 <= self.bounds.collision_free_limit

    def to_dict(self) -> dict[str, Any]:
        """The ``check --json`` object."""
        b = self.bounds

        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {
            "mission": self.mission,
            "law": self.law,
            "gain": self.gain,
            "n": b.n,
            "n_followers": b.n_followers,
            "m": b.m,
            "lambda_min": b.lambda_min,
            "kappa": b.kappa,
            "c": b.c,
            "s0": b.s0,
            "xi0": b.xi0,
            "hbar_norm": b.hbar_norm,
            "bound": {
                "min": self.bound_min,
                "min_at": self.bound_min_at,
                "max": self.bound_max,
                "horizon": self.horizon,
            },
            "bounds": {
                "kf_23": {
                    "required": b.kf_required,
                    "gain": self.gain,
                    "applies": self.kf_applies,
                    "holds": self.kf_holds,
                },
                "gamma_40": {
                    "required": b.gamma_required,
                    "gain": self.gain,
                    "applies": self.gamma_applies,
                    "holds": self.gamma_holds,
                },
                "collision_free_39": {
                    "limit": b.collision_free_limit,
                    "xi0": b.xi0,
                    "applies": self.law in COLLISION_FREE_LAWS,
                    "holds": self.collision_free_holds,
                },
                "theorem_4": {
                    "psi": num(b.psi),
                    "omega_radius": num(b.omega_radius),
                    "q": self.bound_max,
                },
            },
            "sampled_loop": self.loop.to_dict(),
            "warnings": list(self.warnings),
            "notes": list(self.notes),
            "refusals": [{"field": r.field, "reason": r.reason} for r in self.refusals],
            "prediction": None
            if self.prediction is None
            else {
                **self.prediction.to_dict(),
                "lag_source": self.lag_source,
                "fixes": [{"change": f.change, **f.prediction.to_dict()} for f in self.fixes],
            },
        }


def bound_range(
    mission: Mission, horizon: float, samples: int = 6001
) -> tuple[float, float, float]:
    """``(min, t_at_min, max)`` of ``protocol.bound`` on a grid over [0, horizon]."""
    t = np.linspace(0.0, horizon, samples)
    values = np.asarray(mission.protocol.bound(t), dtype=float)
    if not np.isfinite(values).all():
        k = int(np.flatnonzero(~np.isfinite(values))[0])
        return math.nan, float(t[k]), math.nan
    k = int(np.argmin(values))
    return float(values[k]), float(t[k]), float(values.max())


def check_mission(
    mission: Mission,
    *,
    law: str | None = None,
    gain: float | None = None,
    horizon: float = DEFAULT_HORIZON,
    predict: bool = False,
    lag: float | None = None,
    latency: float | None = None,
) -> CheckReport:
    """Evaluate the paper's conditions and our rules for ``mission``.

    ``law``/``gain`` override the mission's protocol (as ``simulate --law/--gain`` do).
    ``predict``: also fly the sampled loop offline for ``horizon`` s
    (:func:`gcs_bearing.offline.held.predict_held`) against a vehicle whose velocity lags by
    ``lag`` s (None: :func:`~gcs_bearing.offline.held.default_lag`) with bearings ``latency``
    s old (None: :func:`~gcs_bearing.offline.held.default_latency`).
    """
    proto = mission.protocol
    law = law or proto.law
    gain = float(gain if gain is not None else proto.gain)
    geo = mission.geometry()
    refusals: list[Refusal] = []
    warnings: list[str] = []

    what = "R(t)" if law in GAIN_23_LAWS else "Q(t)"
    q_min, q_min_at, q_max = bound_range(mission, horizon)
    if not math.isfinite(q_min):
        refusals.append(
            Refusal(
                "protocol.bound",
                f"{what} = {proto.bound.text!r} is not finite at t = {q_min_at:g} s",
            )
        )
        q_for_rules = 1.0
    else:
        if q_min < 0:
            refusals.append(
                Refusal(
                    "protocol.bound",
                    f"{what} = {proto.bound.text!r} is negative "
                    f"({q_min:.3g} at t = {q_min_at:.3g} s) "
                    f"on [0, {horizon:g}] s; it bounds a norm and must be non-negative "
                    "(for (67) use 1 + sin(t/10)**2, as configs/case1.yaml does)",
                )
            )
        q_for_rules = max(q_max, 0.0)

    bounds = formation.Bounds.evaluate(
        geo.p_star,
        geo.p0,
        geo.edges,
        geo.n_leaders,
        epsilon=proto.epsilon,
        q_max=q_for_rules,
        c=proto.c,
    )
    loop = sampled.sampled_loop(
        geo.p_star,
        geo.edges,
        geo.n_leaders,
        law=law,
        gain=gain,
        bound_max=q_for_rules,
        epsilon=proto.epsilon,
        delta=proto.delta,
        rate_hz=mission.control.rate_hz,
        lag=mission.simulation.velocity_tau,
    )

    if law == "fault_tolerant_literal":
        warnings.append(LITERAL_WARNING)
    xi_ok = bounds.xi0 <= bounds.collision_free_limit
    if law in COLLISION_FREE_LAWS and not xi_ok:
        per = formation.formation_error(geo.p0, geo.p_star, geo.n_leaders)[1]
        worst = geo.n_leaders + int(np.argmax(per))
        refusals.append(
            Refusal(
                f"agents.{worst}.initial",
                "the start breaks the collision-free condition (39): "
                f"||xi(0)|| = {bounds.xi0:.4g} > (kappa - c)/sqrt(N_f) = "
                f"({bounds.kappa:.4g} - {bounds.c:.4g})/sqrt({bounds.n_followers}) "
                f"= {bounds.collision_free_limit:.4g}; "
                f"follower {int(geo.ids[worst])} starts farthest "
                f"off target ({float(per.max()):.3g} m); "
                "move the followers closer to their targets "
                "(or set protocol.c smaller), or pass --force",
            )
        )
    if law in GAIN_23_LAWS and not gain > bounds.kf_required:
        warnings.append(
            f"protocol.gain: k_f = {gain:g} does not meet (23), "
            "k_f > 4 N N_f S_0/(lambda_min M c) = "
            f"{bounds.kf_required:.4g} (with S_0 = {bounds.s0:.3g}, c = {bounds.c:.3g}); (23) is "
            "sufficient, not necessary, and depends on the trajectory through S_0"
        )
    if law in COLLISION_FREE_LAWS and not gain >= bounds.gamma_required:
        warnings.append(
            f"protocol.gain: Gamma = {gain:g} does not meet (40), "
            "Gamma >= 2 sqrt(N_f/lambda_min) = "
            f"{bounds.gamma_required:.4g}; (40) is sufficient, not necessary"
        )
    warnings.extend(_loop_warnings(loop, law))
    warnings.extend(velocity_limit_warnings(mission))
    ctl = mission.control
    lead = ctl.lead if ctl.lead is not None else (PRIOR_LEAD if ctl.tuning == "auto" else 0.0)
    notes = _lead_notes(loop, lead)
    prediction: HeldPrediction | None = None
    fixes: list[Fix] = []
    source = ""
    if predict:
        if lag is None:
            lag, source = default_lag(mission)
        else:
            source = "--lag"
        latency = default_latency(mission) if latency is None else latency
        flown = mission.model_copy(
            update={"protocol": proto.model_copy(update={"law": law, "gain": gain})}
        )
        prediction = predict_held(flown, lag=lag, latency=latency, until=horizon)
        chatters = law in ("collision_free", "fault_tolerant_literal")  # warned above already
        if not prediction.stable and loop.ok and not chatters:
            fixes = suggest_fix(flown, lag=lag, latency=latency, until=horizon)
            refusals.append(Refusal(_fix_field(fixes), _prediction_reason(prediction, fixes)))
        elif not prediction.stable:
            field = f"protocol.{loop.layer}" if loop.layer is not None else "protocol.gain"
            warnings.append(f"{field}: {_prediction_reason(prediction, None)}")
    return CheckReport(
        mission=mission.name,
        law=law,
        gain=gain,
        horizon=horizon,
        bound_min=q_min,
        bound_min_at=q_min_at,
        bound_max=q_max,
        bounds=bounds,
        loop=loop,
        warnings=tuple(warnings),
        refusals=tuple(refusals),
        notes=tuple(notes),
        prediction=prediction,
        fixes=tuple(fixes),
        lag_source=source,
    )


def _fix_field(fixes: list[Fix]) -> str:
    """The field a prediction's refusal names: the first fix's, else the control rate."""
    if not fixes:
        return "control.rate_hz"
    words = [w.strip(":,") for w in fixes[0].change.split()]
    return next((w for w in words if w.startswith(("control.", "protocol."))), "control.rate_hz")


def _prediction_reason(p: HeldPrediction, fixes: list[Fix] | None) -> str:
    """Why a predicted loop is refused: its numbers, and what holds instead (``fixes`` None:
    not searched, the loop is only warned about)."""
    held = "diverges" if not math.isfinite(p.held_error) else f"holds ||xi|| {p.held_error:.3g} m"
    swing = f" (swinging {p.swing:.3g} m)" if math.isfinite(p.swing) else ""
    cuts = (
        f"the coordinator's chatter guard lowers {p.gain_cuts} follower(s)' loop gain (to "
        f"{p.loop_gain:g}) and it then "
        if p.gain_cuts
        else "it "
    )
    text = (
        f"the sampled loop at {p.rate_hz:g} Hz {p.verdict} on a vehicle whose velocity lags "
        f"by {p.lag:g} s with bearings {p.latency:g} s old: predicted, {cuts}{held}{swing} "
        f"over the last {HELD_WINDOW:g} s with {100 * min(p.saturated_share, 1.0):.0f} % of "
        f"the commands at max_speed (at most {100 * MAX_SATURATED_SHARE:g} %); "
    )
    if fixes is None:
        return text + "the sampled-loop rule's warning says how to fix it"
    if fixes:
        text += "fix: " + ", or ".join(str(f) for f in fixes)
    else:
        text += "no lower gain, faster rate or wider boundary layer tried holds it"
    return text + "; or pass --lag/--latency for the vehicle you fly, or --force"


#: Without control.lead a layer this many times ε_min was the thinnest that flew on vehicle-sim.
LEAD_FREE_FACTOR = 2.6


def velocity_limit_warnings(mission: Mission) -> list[str]:
    """Where ``control.max_speed`` exceeds what PX4 flies by default: the vehicle clips an
    offboard velocity per axis (and the coordinator, which reads each vehicle's values, clips
    the same way), so commands above a limit are not flown as the law computed them."""
    speed = float(mission.control.max_speed)
    xy, up, down = VELOCITY_LIMITS
    names = dict(zip(("xy", "up", "down"), VELOCITY_LIMIT_PARAMS, strict=True))
    out = []
    if speed > xy:
        out.append(
            f"control.max_speed: {speed:g} m/s is above PX4's default {names['xy']} "
            f"({xy:g} m/s): horizontal commands above it are clipped"
        )
    if mission.dimension == 3 and speed > down:
        over = [f"{names['down']} ({down:g} m/s)"] + (
            [f"{names['up']} ({up:g} m/s)"] if speed > up else []
        )
        out.append(
            f"control.max_speed: {speed:g} m/s is above PX4's default "
            f"{' and '.join(over)}: vertical commands above them are clipped; set the "
            "vehicles' limits higher or max_speed lower if the formation needs them"
        )
    return out


def _lead_notes(loop: sampled.SampledLoop, lead: float) -> list[str]:
    """A note, not a warning: the rule's model (ZOH + velocity lag) is optimistic without lead."""
    if not loop.ok or loop.layer is None or loop.layer_min is None or lead > 0:
        return []
    if loop.layer_value is None or loop.layer_value >= LEAD_FREE_FACTOR * loop.layer_min:
        return []
    return [
        (
            f"protocol.{loop.layer}: the sampled-loop rule models a zero-order hold and a "
            f"{loop.lag:g} s velocity lag only. Against vehicle-sim (attitude loop, telemetry "
            "age) case 3 at 50 Hz limit-cycled for epsilon 0.1-0.2 (||xi|| ~ 0.4-0.7) with "
            "control.lead = 0 and flew from epsilon 0.25 (~2.6 epsilon_min); with control.lead = "
            "0.1 s, epsilon 0.1 flew at ||xi|| ~ 0.03-0.05 on an idle machine but limit-cycled "
            "under CPU load; 0.25 with control.integral 3 did not (configs/case3-mavlink.yaml). "
            f"Set control.lead to the vehicle's velocity lag, or widen {loop.layer} to "
            f">= {LEAD_FREE_FACTOR * loop.layer_min:.3g}."
        )
    ]


def _loop_warnings(loop: sampled.SampledLoop, law: str) -> list[str]:
    rate = f"control.rate_hz = {loop.rate_hz:g}"
    if law in ("collision_free", "fault_tolerant_literal"):
        kind = "(37)" if law == "collision_free" else "the literal (9)"
        return [
            (
                f"protocol.law: {kind} has an unbounded gain as zeta -> 0, so a sampled loop "
                f"({rate}) chatters at any rate; fly continuous (51) or fault_tolerant"
            )
        ]
    if loop.ok:
        return []
    period = 1.0 / loop.rate_hz
    detail = (
        f"loop gain g = {loop.loop_gain:.4g}/s, g T = {loop.loop_gain * period:.3g} > "
        f"{sampled.MARGIN} a_crit T = {loop.limit * period:.3g} (docs/theory.md: Choosing "
        "epsilon for a sampled loop)"
    )
    if loop.layer is None:
        return [
            f"protocol.gain: {loop.law} gain {loop.edge_gain:g} is too high for {rate}: {detail}"
        ]
    name = loop.layer
    if math.isfinite(loop.layer_min or math.inf):
        need = (
            f"needs {name} >= {loop.layer_min:.3g} (linearly stable from {loop.layer_stable:.3g})"
        )
    else:
        need = f"cannot be fixed by {name}: lower the gain or raise the rate"
    return [
        (
            f"protocol.{name}: {name} = {loop.layer_value:g} is too thin for {rate}: "
            "a sampled loop "
            f"{need}; {detail}; the paper's value is for the continuous-time model only"
        )
    ]
