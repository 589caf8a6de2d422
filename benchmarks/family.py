"""The coordinator's loop over a family of random formations, against both vehicle responses.

    .venv/bin/python benchmarks/family.py                          # 40 missions x 2 models x 60 s
    .venv/bin/python benchmarks/family.py --missions 4 --until 20  # a quick look
    .venv/bin/python benchmarks/family.py --missions 40 --seed 1 --json > family.json
    .venv/bin/python benchmarks/family.py --report family.json     # its table again

Each mission is drawn at random (``--seed``; mission k comes from the generator seeded with
``(seed, k)``, so it does not depend on ``--missions``) and built as a validated
:class:`~gcs_bearing.mission.Mission`:

- 2-D (at 10 m) or 3-D, 4-12 agents, 2 or 3 leaders; targets at least κ apart (κ drawn in
  4-8 m); a random local sensing graph (each follower to 2-3 of its nearer neighbours, a
  few random edges more, no leader-leader edge), redrawn until B_ff is non-singular with
  λ_min(B_ff) ≥ 0.03 (case 1's is 0.056);
- ``protocol.c`` drawn in 0.2-0.5 κ and the followers' starts off target by 0.3-1 times
  the limit of (39), ‖ξ(0)‖ ≤ (κ − c)/√N_f, every start pair more than c apart;
- the paper's kinds of unknowns on the followers, with random phases and magnitudes up to
  the paper's (1/3 per component): a drift φ_i(p) like (67) (sin(i p π/10) sin(t/10)),
  (70) (sin(i p π/2)) or (71) (t sin(i p π/8)/(t+1)), and a sinusoidal actuator bias like
  (68) (sin(t + (i−1)π/15)) or (72) ((t+2) cos(t + (i−1)π/15)/(6(t+1))); the state delay τ
  of φ_i(p_i(t − τ)) in 0-0.5 s. ``protocol.bound`` is a true Q(t) = φ̃(t) + f̃(t) of what
  was drawn (the mission's statement of its unknowns, as in configs/case*.yaml);
- every control setting at its default (law (51), Γ = 10, ε = 1e-3, ``tuning: auto``, no
  lead, integral or latency set) except ``control.rate_hz: 50``.

A draw that misses a condition is redrawn, at most ``MAX_TRIES`` times, then the run stops
with an error. Each mission is flown for ``--until`` s (60) of forming by `gcs-bearing
run`'s daemon code against vehicle_sim's SimFleet in memory (benchmarks/memflight.py;
the vehicles hover at the starts, or with ``--spawn ground`` boot on the ground, each
with its local frame about its own spawn point, and are armed and climb first), once with
the paper's model (3) and once with PX4's multicopter velocity loop, ``--processes`` (2)
flights at a time.

Per mission and model: the held ‖ξ‖ (median over the last 10 s of forming, from
vehicle-sim's TRUE positions, sampled every tick; the coordinator's own telemetry view is
given too), the share of those ticks on which some follower's flown command was at
``max_speed``, the smallest distance between any two agents over the forming (true
positions), c, and `check`'s prediction of the held error
(:func:`gcs_bearing.offline.held.predict_held` for ``--until`` s, with the lag of the
vehicle model as measured here from vehicle_sim's own physics and `check`'s default
latency, :func:`~gcs_bearing.offline.held.default_latency`; null, with the reason in
``prediction_note``, when it raises). Targets (exit 0 whether met or not; 1 only if a
flight raised): at least 90 % of missions hold ‖ξ‖ ≤ 0.15 m, every mission ≤ 0.5 m, none
with more than 1 % saturated ticks in its last 10 s, the minimum distance above c in every
flight.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import sys
import time
import traceback
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from memflight import EXCHANGE_HZ, MemoryFlight

from gcs_bearing.control import formation
from gcs_bearing.fleet.states import Phase
from gcs_bearing.mission import Mission, MissionError, parse_mission
from gcs_bearing.offline.checks import check_mission
from gcs_bearing.offline.held import default_latency, predict_held
from vehicle_sim.dynamics import Dynamics, DynamicsParams

MODELS = ("paper", "px4")
LAMBDA_MIN = 0.03  # λ_min(B_ff) every drawn formation reaches
AGENTS = (4, 12)  # inclusive
LEADERS = (2, 3)
KAPPA = (4.0, 8.0)  # m: the targets' smallest distance
C_SHARE = (0.2, 0.5)  # c as a share of κ
XI0_SHARE = (0.3, 1.0)  # ‖ξ(0)‖ as a share of (39)'s limit
MAX_DELAY = 0.5  # s
MAX_COMPONENT = 1.0 / 3.0  # m/s: the paper's largest drift or fault per component
ALTITUDE = 10.0  # m: 2-D missions; 3-D formations sit above FLOOR
FLOOR = 5.0
MAX_TRIES = 200  # draws per mission before giving up
HELD_WINDOW = 10.0  # s: the last seconds the held error and the saturation are taken over
TARGETS = {"held_share": 0.90, "held_limit": 0.15, "worst_held": 0.5, "saturated": 0.01}
DRIFTS = ("67", "70", "71")
FAULTS = ("68", "72")


# --------------------------------------------------------------------------- the missions


def _targets(rng: np.random.Generator, n: int, d: int, kappa: float) -> np.ndarray | None:
    """``(n, d)`` points at least ``kappa`` apart in a box that fits them loosely."""
    side = kappa * n ** (1.0 / d) * 1.4
    points: list[np.ndarray] = []
    for _ in range(2000):
        p = rng.uniform(0.0, side, d)
        if all(np.linalg.norm(p - q) >= kappa for q in points):
            points.append(p)
            if len(points) == n:
                out = np.array(points)
                if d == 3:
                    out[:, 2] += FLOOR
                return out
    return None


def _graph(rng: np.random.Generator, p: np.ndarray, n_leaders: int) -> list[tuple[int, int]]:
    """A random local graph (zero-based pairs): each follower to 2-3 of its 4 nearest
    agents, plus up to n/3 random edges; never leader-leader."""
    n = len(p)
    dist = np.linalg.norm(p[:, None] - p[None, :], axis=-1)
    edges: set[tuple[int, int]] = set()
    for i in range(n_leaders, n):
        near = [int(j) for j in np.argsort(dist[i]) if j != i][:4]
        for j in rng.choice(near, size=int(rng.integers(2, 4)), replace=False).tolist():
            edges.add((min(i, j), max(i, j)))
    for _ in range(int(rng.integers(0, n // 3 + 1))):
        i, j = sorted(rng.choice(n, size=2, replace=False).tolist())
        if j >= n_leaders:
            edges.add((i, j))
    return sorted(edges)


def _unknowns(rng: np.random.Generator, d: int) -> tuple[list[str], list[str], str, dict]:
    """The drift φ_i and fault f_i components, the bound Q(t) = φ̃ + f̃, and what was drawn."""
    axes = ("px", "py", "pz")[:d]
    a_phi = round(float(rng.uniform(0.05, MAX_COMPONENT)), 4)
    kind_phi = str(rng.choice(DRIFTS))
    phase = [round(float(x), 4) for x in rng.uniform(0.0, 2 * math.pi, d + 1)]
    sign = ("", "-", "")
    trig = ("sin", "sin", "cos")
    drift = []
    for c, p in enumerate(axes):
        space = {"67": "pi/10", "70": "pi/2", "71": "pi/8"}[kind_phi]
        wave = f"{sign[c]}{a_phi}*{trig[c]}(i*{p}*{space}+{phase[c]})"
        if kind_phi == "67":
            drift.append(f"{wave}*sin(t/10+{phase[d]})")
        elif kind_phi == "70":
            drift.append(wave)
        else:
            drift.append(f"{wave}*t/(t+1)")
    # Each component is at most a_phi times its time envelope: ‖φ_i‖ ≤ √d a_phi env(t).
    k_phi = round(a_phi * math.sqrt(d) + 5e-5, 4)
    phi_bound = {
        "67": f"{k_phi}*abs(sin(t/10+{phase[d]}))",
        "70": f"{k_phi}",
        "71": f"{k_phi}*t/(t+1)",
    }[kind_phi]
    kind_f = str(rng.choice(FAULTS))
    a_f = round(float(rng.uniform(0.05, MAX_COMPONENT)), 4)
    psi = round(float(rng.uniform(0.0, 2 * math.pi)), 4)
    arg = f"t+(i-1)*pi/15+{psi}"
    if kind_f == "68":  # a_f (sin, cos, -cos): ‖f_i‖ ≤ a_f √(d − 1)
        fault = [f"{a_f}*sin({arg})", f"{a_f}*cos({arg})", f"-{a_f}*cos({arg})"][:d]
        k_f = round(a_f * math.sqrt(d - 1) + 5e-5, 4)
        f_bound = f"{k_f}"
    else:  # (72): a_f (t+2)/(t+1) (cos, sin, -cos), at most 2 a_f ≤ 1/3 at t = 0
        a_f = round(a_f / 2, 4)
        env = "(t+2)/(t+1)"
        fault = [f"{a_f}*{env}*cos({arg})", f"{a_f}*{env}*sin({arg})", f"-{a_f}*{env}*cos({arg})"]
        fault = fault[:d]
        k_f = round(a_f * math.sqrt(d - 1) + 5e-5, 4)
        f_bound = f"{k_f}*(t+2)/(t+1)"
    drawn = {"drift": kind_phi, "drift_amplitude": a_phi, "fault": kind_f, "fault_amplitude": a_f}
    return drift, fault, f"{phi_bound}+{f_bound}", drawn


def _draw(rng: np.random.Generator, name: str) -> dict[str, Any] | None:
    """One random mission as mission-file data, or None when this draw misses a condition."""
    d = int(rng.choice([2, 3]))
    n = int(rng.integers(AGENTS[0], AGENTS[1] + 1))
    n_leaders = int(rng.integers(LEADERS[0], LEADERS[1] + 1))
    kappa_want = float(rng.uniform(*KAPPA))
    p_star = _targets(rng, n, d, kappa_want)
    if p_star is None:
        return None
    edges = None
    for _ in range(20):
        pairs = _graph(rng, p_star, n_leaders)
        e = np.array(pairs, dtype=np.intp)
        if formation.lambda_min_ff(p_star, e, n_leaders) >= LAMBDA_MIN:
            edges = e
            break
    if edges is None:
        return None
    kappa = formation.kappa(p_star)
    c = round(float(rng.uniform(*C_SHARE)) * kappa, 3)
    nf = n - n_leaders
    limit = (kappa - c) / math.sqrt(nf)
    p0 = None
    for _ in range(20):
        direction = rng.normal(size=(nf, d))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        share = np.sqrt(rng.dirichlet(np.ones(nf)))  # ‖ξ(0)‖² split among the followers
        size = float(rng.uniform(*XI0_SHARE)) * limit
        trial = p_star.copy()
        trial[n_leaders:] += direction * (share * size)[:, None]
        trial = np.round(trial, 4)
        xi0 = float(formation.formation_error(trial, p_star, n_leaders)[0])
        if (
            formation.collision_free(xi0, kappa, c, nf)
            and float(formation.min_distance(trial)) > c
            and (d == 2 or float(trial[:, 2].min()) > 1.0)
        ):
            p0 = trial
            break
    if p0 is None:
        return None
    drift, fault, bound, drawn = _unknowns(rng, d)
    ids = list(range(1, n + 1))
    agents = []
    for k, a in enumerate(ids):
        entry: dict[str, Any] = {
            "id": a,
            "role": "leader" if k < n_leaders else "follower",
            "target": [round(float(x), 4) for x in p_star[k]],
        }
        if k >= n_leaders:
            entry["initial"] = [float(x) for x in p0[k]]
        agents.append(entry)
    data: dict[str, Any] = {
        "name": name,
        "dimension": d,
        "agents": agents,
        "edges": [[ids[i], ids[j]] for i, j in edges.tolist()],
        "protocol": {"c": c, "bound": bound},
        "control": {"rate_hz": 50},
        "simulation": {
            "nonlinearity": drift,
            "fault": fault,
            "delay": round(float(rng.uniform(0.0, MAX_DELAY)), 3),
        },
        "bus": {"prefix": f"gcs_bearing/{name}"},
        "family": drawn,  # not a mission field: what was drawn (dropped before parsing)
    }
    if d == 2:
        data["altitude"] = ALTITUDE
    return data


def mission_of(data: dict[str, Any]) -> Mission:
    """The validated mission of one drawn entry."""
    return parse_mission({k: v for k, v in data.items() if k != "family"}, data["name"])


def qualifies(mission: Mission) -> str | None:
    """Why ``mission`` is not a family member (None: it is): λ_min(B_ff), (39), check's
    refusals."""
    geo = mission.geometry()
    lam = formation.lambda_min_ff(geo.p_star, geo.edges, geo.n_leaders)
    if not lam >= LAMBDA_MIN:
        return f"lambda_min(B_ff) = {lam:.4g} < {LAMBDA_MIN}"
    report = check_mission(mission)
    b = report.bounds
    if not formation.collision_free(b.xi0, b.kappa, b.c, b.n_followers):
        return f"(39) broken: ||xi(0)|| = {b.xi0:.4g} > {b.collision_free_limit:.4g}"
    if report.refusals:
        return str(report.refusals[0])
    return None


def draw_mission(seed: int, k: int) -> dict[str, Any]:
    """Mission ``k`` of the family of ``seed``: mission-file data that validates and qualifies."""
    rng = np.random.default_rng([seed, k])
    name = f"family-s{seed}-m{k:02d}"
    for _ in range(MAX_TRIES):
        data = _draw(rng, name)
        if data is None:
            continue
        try:
            if qualifies(mission_of(data)) is None:
                return data
        except MissionError:
            continue
    raise RuntimeError(f"{name}: no qualifying draw in {MAX_TRIES} tries")


def draw_family(seed: int, count: int) -> list[dict[str, Any]]:
    return [draw_mission(seed, k) for k in range(count)]


# --------------------------------------------------------------------------- the vehicles


def step_time_constant(model: str, step: float = 1.0) -> float:
    """Time (s) vehicle_sim's physics takes to reach 63 % of a horizontal velocity step, from
    a hover, with the mission defaults (no fault or drift)."""
    prm = DynamicsParams(model=model, dimension=2)  # type: ignore[arg-type]
    dyn = Dynamics(prm, np.array([1]), np.array([True]), np.array([[0.0, 0.0, ALTITUDE]]))
    armed = np.array([True])
    t = 0.0
    for _ in range(round(1.0 / prm.dt)):  # a second of hover first
        dyn.step(t, np.zeros((1, 3)), armed)
        t += prm.dt
    u = np.array([[step, 0.0, 0.0]])
    for k in range(1, round(5.0 / prm.dt)):
        dyn.step(t, u, armed)
        t += prm.dt
        if dyn.velocity[0, 0] >= (1.0 - math.exp(-1.0)) * step:
            return k * prm.dt
    return math.inf


# --------------------------------------------------------------------------- one flight


def predict(mission: Mission, lag: float, until: float) -> tuple[dict[str, Any] | None, str | None]:
    """`check`'s prediction for ``mission`` against a vehicle of velocity lag ``lag`` (s), at
    `check`'s default latency: :meth:`HeldPrediction.to_dict` and None, or None and why there
    is none (:func:`predict_held` raised: reported, not fatal)."""
    try:
        latency = default_latency(mission)
        return predict_held(mission, lag=lag, latency=latency, until=until).to_dict(), None
    except Exception as exc:
        return None, f"predict_held raised {type(exc).__name__}: {exc}"


Task = tuple[dict[str, Any], str, float, float, str]  # mission data, model, until, lag, spawn


def fly(task: Task) -> dict[str, Any]:
    """One mission against one vehicle model: the figures of one ``missions`` entry."""
    data, model, until, lag, spawn = task
    mission = mission_of(data)
    geo = mission.geometry()
    ctl = mission.control
    limit = float(ctl.max_speed) * (1.0 - 1e-6)
    flight = MemoryFlight(
        mission,
        until=until,
        vehicle_model=model,  # type: ignore[arg-type]
        spawn=spawn,  # type: ignore[arg-type]
    )
    fleet, coord = flight.fleet, flight.coord
    t_s: list[float] = []
    true_xi: list[float] = []
    seen_xi: list[float] = []
    saturated: list[bool] = []
    closest: list[float] = []

    def sample(f: MemoryFlight, now: float) -> list:
        report = coord.last_report
        if report is None or report.now != now or report.phase is not Phase.FORMING:
            return []
        fleet.advance(now)
        p = mission.from_enu(fleet.dynamics.position)
        t_s.append(report.t)
        true_xi.append(float(formation.formation_error(p, geo.p_star, geo.n_leaders)[0]))
        seen_xi.append(report.xi_norm)
        saturated.append(bool(np.linalg.norm(report.commands, axis=1).max() >= limit))
        closest.append(float(formation.min_distance(p)))
        return []

    wall = time.perf_counter()
    done = flight.fly(until + 120.0, on_tick=sample)
    wall = time.perf_counter() - wall
    t = np.array(t_s)
    last = t >= (t[-1] if t.size else 0.0) - HELD_WINDOW
    rates = [v for v in flight.daemon.rates.hz.tolist() if v > 0]
    delivered = float(np.median(rates)) if rates else math.nan
    prediction, why = predict(mission, lag, until)
    lam = formation.lambda_min_ff(geo.p_star, geo.edges, geo.n_leaders)
    cuts = sum("loop gain" in line for line in flight.log)
    return {
        "name": mission.name,
        "model": model,
        "dimension": mission.dimension,
        "agents": geo.n,
        "leaders": geo.n_leaders,
        "edges": geo.m,
        "lambda_min": lam,
        "delay": mission.simulation.delay,
        **data["family"],
        "held_error": float(np.median(np.array(true_xi)[last])) if t.size else None,
        "held_error_coordinator": float(np.median(np.array(seen_xi)[last])) if t.size else None,
        "final_error": true_xi[-1] if true_xi else None,
        "saturated_share": float(np.mean(np.array(saturated)[last])) if t.size else None,
        "min_distance": min(closest) if closest else None,
        "c": float(mission.protocol.c or math.nan),
        "predicted_error": None if prediction is None else prediction["held_error"],
        "prediction_note": why,
        "prediction": prediction,
        "lag": lag,
        "latency": None if prediction is None else prediction["latency"],
        "delivered_hz": delivered,
        "forming_s": float(t[-1]) if t.size else 0.0,
        "exit": done.code,
        "reason": done.reason,
        "gain_cuts": cuts,
        "wall_s": wall,
    }


def _fly_safely(task: Task) -> dict[str, Any]:
    try:
        return fly(task)
    except Exception:
        return {"name": task[0]["name"], "model": task[1], "error": traceback.format_exc()}


# --------------------------------------------------------------------------- the report


def _spread(values: list[float]) -> dict[str, float] | None:
    """Smallest, median and largest of ``values`` (None when there are none)."""
    if not values:
        return None
    return {"min": min(values), "median": float(np.median(values)), "max": max(values)}


def summarise(entries: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for model in MODELS:
        rows = [e for e in entries if e["model"] == model and "error" not in e]
        held = [e["held_error"] for e in rows if e["held_error"] is not None]
        sat = [e["saturated_share"] for e in rows if e["saturated_share"] is not None]
        out[model] = {
            "missions": len(rows),
            "share_within_0_15": (
                sum(h <= TARGETS["held_limit"] for h in held) / len(rows) if rows else None
            ),
            "worst_held": max(held) if held else None,
            "median_held": float(np.median(held)) if held else None,
            "worst_saturated_share": max(sat) if sat else None,
            "collisions": sum(
                e["min_distance"] is None or not e["min_distance"] > e["c"] for e in rows
            ),
            "flights_not_exit_0": sum(e["exit"] != 0 for e in rows),
            "predictions_missing": sum(e["predicted_error"] is None for e in rows),
            "predicted_over_held": _spread(
                [
                    e["predicted_error"] / e["held_error"]
                    for e in rows
                    if e["predicted_error"] is not None and e["held_error"]
                ]
            ),
        }
        s = out[model]
        s["targets"] = {
            "share_within_0_15 >= 0.9": bool(
                s["share_within_0_15"] is not None
                and s["share_within_0_15"] >= TARGETS["held_share"]
            ),
            "worst_held <= 0.5": bool(
                s["worst_held"] is not None and s["worst_held"] <= TARGETS["worst_held"]
            ),
            "worst_saturated_share <= 0.01": bool(
                s["worst_saturated_share"] is not None
                and s["worst_saturated_share"] <= TARGETS["saturated"]
            ),
            "collisions == 0": s["collisions"] == 0 and len(rows) > 0,
        }
    return out


def _num(x: Any, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def print_report(report: dict[str, Any], out: Any) -> None:
    print(
        f"{len(report['missions']) // len(MODELS)} missions x {len(MODELS)} models, "
        f"{report['until']:g} s of forming each at 50 Hz, seed {report['seed']}, "
        f"{report['processes']} processes: {report['wall_s']:.0f} s wall",
        file=out,
    )
    lags = ", ".join(f"{m} {v:.3f} s" for m, v in report["lags"].items())
    print(f"velocity step to 63 % in vehicle_sim: {lags}", file=out)
    print(f"held error from: {report['held_from']}; prediction: {report['prediction']}", file=out)
    print(
        f"{'mission':<16} {'model':<5} d  N L  λmin  delay kinds   held  (coord) sat%  "
        f"min dist   c      pred   exit",
        file=out,
    )
    for e in report["missions"]:
        if "error" in e:
            print(
                f"{e['name']:<16} {e['model']:<5} FAILED: {e['error'].splitlines()[-1]}", file=out
            )
            continue
        sat = None if e["saturated_share"] is None else 100 * e["saturated_share"]
        print(
            f"{e['name']:<16} {e['model']:<5} {e['dimension']} {e['agents']:>2} {e['leaders']} "
            f"{e['lambda_min']:.3f} {e['delay']:.2f}  {e['drift']}/{e['fault']} "
            f"{_num(e['held_error'], '6.3f')} ({_num(e['held_error_coordinator'], '5.3f')}) "
            f"{_num(sat, '5.1f')} {_num(e['min_distance'], '7.2f')} {e['c']:6.2f} "
            f"{_num(e['predicted_error'], '6.3f')} {e['exit']:>3}",
            file=out,
        )
    for model, s in report["summary"].items():
        share, sat = s["share_within_0_15"], s["worst_saturated_share"]
        print(
            f"{model}: {s['missions']} missions, held <= 0.15 m in "
            f"{_num(None if share is None else 100 * share, '.0f')} %, worst held "
            f"{_num(s['worst_held'], '.3f')} m (median {_num(s['median_held'], '.3f')}), "
            f"worst saturated share {_num(None if sat is None else 100 * sat, '.1f')} %, "
            f"collisions {s['collisions']}, flights not ending 0: {s['flights_not_exit_0']}",
            file=out,
        )
        ratio = s["predicted_over_held"]
        print(
            "  predicted / held: "
            + (
                "-"
                if ratio is None
                else f"{ratio['min']:.2f} to {ratio['max']:.2f} (median {ratio['median']:.2f})"
            )
            + f"; predictions missing (predict_held raised): {s['predictions_missing']}",
            file=out,
        )
        for target, met in s["targets"].items():
            print(f"  target {target}: {'met' if met else 'NOT met'}", file=out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--missions", type=int, default=40)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--until", type=float, default=60.0, help="s of forming per flight")
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--models", nargs="+", choices=MODELS, default=list(MODELS))
    ap.add_argument(
        "--spawn",
        choices=("air", "ground"),
        default="air",
        help="vehicle-sim's spawn: hovering at the starts, or on the ground, each vehicle's "
        "local frame about its own spawn point (armed and climbed first)",
    )
    ap.add_argument("--json", action="store_true", help="one JSON object on stdout")
    ap.add_argument(
        "--report",
        type=Path,
        metavar="FILE",
        help="fly nothing: print the table of an earlier run's --json output",
    )
    args = ap.parse_args(argv)
    if args.report is not None:
        print_report(json.loads(args.report.read_text()), sys.stdout)
        return 0
    log = sys.stderr if args.json else sys.stdout
    started = time.perf_counter()
    family = draw_family(args.seed, args.missions)
    lags = {m: step_time_constant(m) for m in args.models}
    tasks = [
        (data, model, args.until, lags[model], args.spawn)
        for data in family
        for model in args.models
    ]
    # The largest fleets first, so the two workers finish together.
    order = sorted(range(len(tasks)), key=lambda k: -len(tasks[k][0]["agents"]))
    entries: list[dict[str, Any]] = []
    with multiprocessing.Pool(max(1, args.processes)) as pool:
        for entry in pool.imap_unordered(_fly_safely, [tasks[k] for k in order]):
            entries.append(entry)
            held = entry.get("held_error")
            print(
                f"[{len(entries)}/{len(tasks)}] {entry['name']} {entry['model']}: "
                + (
                    "FAILED"
                    if "error" in entry
                    else f"held {_num(held, '.3f')} m, {entry['wall_s']:.0f} s wall"
                ),
                file=sys.stderr,
                flush=True,
            )
    rank = {(t[0]["name"], t[1]): k for k, t in enumerate(tasks)}
    entries.sort(key=lambda e: rank[(e["name"], e["model"])])
    report = {
        "seed": args.seed,
        "until": args.until,
        "rate_hz": 50,
        "processes": args.processes,
        "spawn": args.spawn,
        "exchange_hz": EXCHANGE_HZ,
        "lags": lags,
        "held_from": "vehicle-sim's true positions (SimFleet), every tick; "
        "held_error_coordinator is the coordinator's telemetry view",
        "prediction": "gcs_bearing.offline.held.predict_held(mission, lag=<the model's lag>, "
        "latency=default_latency(mission), until=--until)",
        "targets": TARGETS,
        "wall_s": time.perf_counter() - started,
        "load_avg": os.getloadavg()[0],
        "missions": entries,
        "summary": summarise(entries),
    }
    print_report(report, log)
    if args.json:
        print(json.dumps(report, indent=1))
    return 1 if any("error" in e for e in entries) else 0


if __name__ == "__main__":
    sys.exit(main())
