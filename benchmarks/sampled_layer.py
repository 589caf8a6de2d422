"""How thin a boundary layer can a sampled loop fly? The measurements behind `check`'s ε rule.

A model of the MAVLink loop (docs/theory.md, Choosing ε for a sampled loop): the law
(51)+(52) is evaluated every T = 1/rate and held (zero-order hold), the vehicle's velocity
follows the held command with a first-order lag τ = 0.1 s, commands are limited to 5 m/s,
and the drift/fault of the mission act on the followers. Physics: semi-implicit
Euler at 1 kHz.

For each (rate, ε) it prints

- the final fleet ‖ξ‖ and its largest value over the last 5 s, with the mission's
  φ_i and f_i (30 s run from the mission's start);
- the same with no drift and no fault at all, started 1 mm off the target, with
  Q frozen at its t = 30 s value: a pure test of the sampled loop, where any
  residual is a limit cycle of the loop itself;
- the rule's verdict (:mod:`gcs_bearing.control.sampled`): g/a_crit and accepted or not.

Run: ``.venv/bin/python benchmarks/sampled_layer.py [MISSION] [--quick]``
(about a minute for the full table on one core).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from gcs_bearing.control import formation as F
from gcs_bearing.control import sampled
from gcs_bearing.control.laws import make_law
from gcs_bearing.mission import Mission, load_mission

ROOT = Path(__file__).resolve().parents[1]
H = 1.0e-3  # physics step, s
LAG = 0.1  # vehicle velocity lag, s
VMAX = 5.0  # command limit, m/s

TABLE = [
    (50, 1e-3),
    (50, 0.05),
    (50, 0.085),
    (50, 0.095),
    (50, 0.1),
    (50, 0.11),
    (50, 0.2),
    (100, 0.04),
    (100, 0.045),
    (100, 0.05),
    (250, 0.016),
    (250, 0.018),
    (250, 0.02),
]
QUICK = [(50, 1e-3), (50, 0.095), (50, 0.1), (50, 0.11)]


def fly(
    mission: Mission, rate: float, epsilon: float, *, until: float, disturbed: bool
) -> np.ndarray:
    """Fleet ‖ξ‖ sampled every 0.1 s of one sampled-loop run."""
    g = mission.geometry()
    nl, nf, d = g.n_leaders, g.n_followers, g.d
    pairs, owner = F.follower_edges(g.edges, nl)
    beta_star = F.bearings(g.p_star, pairs)
    law = make_law(mission.protocol, law="continuous", epsilon=epsilon)
    drift, fault = mission.simulation.drift(), mission.simulation.actuator_fault()
    ids = g.ids[nl:]
    p = g.p0.copy()
    t0 = 0.0
    if not disturbed:
        p = g.p_star.copy()
        p[nl:] += 1e-3 * np.random.default_rng(0).standard_normal((nf, d))
        t0 = 30.0
    v = np.zeros((nf, d))
    cmd = np.zeros((nf, d))
    hold = round(1.0 / (rate * H))
    errors = []
    for k in range(round(until / H)):
        t = k * H
        if k % hold == 0:  # the sampled controller: bearings in, held velocity out
            cmd = law(F.bearings(p, pairs), beta_star, owner, nf, t + t0 if disturbed else t0)
            speed = np.linalg.norm(cmd, axis=-1, keepdims=True)
            cmd = cmd * np.minimum(1.0, VMAX / np.maximum(speed, 1e-12))
        v += H * (cmd - v) / LAG
        step = v.copy()
        if disturbed:
            if drift is not None:
                step += drift(t, ids, p[nl:])
            if fault is not None:
                step += fault(t, ids, p[nl:])
        p[nl:] += H * step
        if k % 100 == 0:
            errors.append(F.formation_error(p, g.p_star, nl)[0])
    return np.array(errors)


def main(argv: list[str]) -> None:
    quick = "--quick" in argv
    paths = [a for a in argv if not a.startswith("--")]
    mission = load_mission(paths[0] if paths else ROOT / "configs" / "case3.yaml")
    g = mission.geometry()
    q_max = float(np.max(mission.protocol.bound(np.linspace(0, 60, 601))))
    print(
        f"{mission.name}: Gamma {mission.protocol.gain:g}, Q_max {q_max:.3g}, lag {LAG} s, "
        f"limit {VMAX} m/s, margin {sampled.MARGIN}"
    )
    print(
        f"{'rate':>5} {'eps':>7} | {'xi end':>8} {'xi max5s':>8} | {'no drift':>9} {'max5s':>9} |"
        f" {'g/a_crit':>8} rule"
    )
    started = time.perf_counter()
    for rate, eps in QUICK if quick else TABLE:
        dist = fly(mission, rate, eps, until=30.0, disturbed=True)
        pure = fly(mission, rate, eps, until=10.0, disturbed=False)
        loop = sampled.sampled_loop(
            g.p_star,
            g.edges,
            g.n_leaders,
            law="continuous",
            gain=mission.protocol.gain,
            bound_max=q_max,
            epsilon=eps,
            delta=mission.protocol.delta,
            rate_hz=rate,
        )
        verdict = "accept" if loop.ok else "REFUSE"
        print(
            f"{rate:5g} {eps:7.3g} | {dist[-1]:8.3g} {dist[-50:].max():8.3g} | {pure[-1]:9.2g} "
            f"{pure[-30:].max():9.2g} | {loop.loop_gain / loop.critical_gain:8.3f} {verdict}",
            flush=True,
        )
    print(f"({time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    main(sys.argv[1:])
