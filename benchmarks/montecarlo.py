"""Case 4's Monte Carlo (Fig. 11): how fast the offline simulator runs it, and how accurately.

    .venv/bin/python benchmarks/montecarlo.py                    # 50 runs x 20 s, both laws,
                                                                 # + Euler 1e-4 reference (~2 min)
    .venv/bin/python benchmarks/montecarlo.py --skip-reference   # timing only, a few seconds
    .venv/bin/python benchmarks/montecarlo.py --runs 10 --json

Both laws (continuous (51) with Γ = 10, ε = 1e-3, and the baseline u = Σ ζ) fly the
same K random starts (uniform in [−5, 5]², ``--seed``) for ``--until`` seconds with
``simulate``'s default integrator (the linearly implicit fixed step, dt = 0.01 s,
``--dt``). Printed per law: wall time of the whole ``simulate`` call (integration
plus sampling of commands and metrics), run·steps/s (K × until/dt over that wall
time), final ‖ξ‖ mean/max, converged runs, near-collisions.

The reference is forward Euler at dt = 1e-4 on the same starts. Accuracy: run k's
final ‖ξ‖ is "within 10 %" when |ξ_k − ξ_k^Euler| ≤ 0.1 · max(ξ_k^Euler, 1e-4 m) —
relative, with an absolute floor of 0.1 mm so that a near-zero error is not
compared against rounding. The target: total wall ≤ 10 s for both laws, every run
within 10 %. Exit status 1 when the accuracy target is missed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from gcs_bearing.mission import load_mission
from gcs_bearing.offline.simulate import random_starts, simulate, summary

ROOT = Path(__file__).resolve().parents[1]
LAWS = ("continuous", "baseline")
FLOOR = 1e-4  # m: absolute floor of the relative comparison
TOLERANCE = 0.10
TIME_TARGET = 10.0  # s, both laws


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mission", type=Path, default=ROOT / "configs" / "case4.yaml")
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--until", type=float, default=20.0)
    ap.add_argument(
        "--dt", type=float, default=None, help="step of the fast integrator (default: simulate's)"
    )
    ap.add_argument("--reference-dt", type=float, default=1e-4)
    ap.add_argument("--skip-reference", action="store_true")
    ap.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = ap.parse_args(argv)

    mission = load_mission(args.mission)
    starts = random_starts(mission, args.runs, args.seed)
    log = sys.stderr if args.json else sys.stdout
    report: dict = {"mission": mission.name, "runs": args.runs, "until": args.until, "laws": {}}

    # Warm-up (imports, caches) outside the timing.
    simulate(mission, until=0.05, starts=starts[:1])

    total = 0.0
    fast: dict[str, np.ndarray] = {}
    for law in LAWS:
        t0 = time.perf_counter()
        result = simulate(mission, until=args.until, dt=args.dt, starts=starts, law=law)
        wall = time.perf_counter() - t0
        total += wall
        s = summary(mission, result, law)
        steps = args.until / result.dt if result.dt else float(result.evaluations)
        fast[law] = result.xi[:, -1]
        entry = {
            "method": result.method,
            "dt": result.dt,
            "wall_s": wall,
            "integration_s": result.wall_time,
            "run_steps_per_s": args.runs * steps / wall,
            "formation_error_mean": s["formation_error_mean"]
            if args.runs > 1
            else s["formation_error"],
            "formation_error_max": s["formation_error_max"]
            if args.runs > 1
            else s["formation_error"],
            "converged_runs": s.get("converged_runs", int(s["converged_at"] is not None)),
            "near_collisions": s.get("near_collisions"),
        }
        report["laws"][law] = entry
        print(
            f"{law:11s} {result.method} dt={result.dt}: wall {wall:.2f} s (integration "
            f"{result.wall_time:.2f} s), {entry['run_steps_per_s']:.3g} run·steps/s, final ||xi|| "
            f"mean {entry['formation_error_mean']:.4g} max {entry['formation_error_max']:.4g} m, "
            f"converged {entry['converged_runs']}/{args.runs}, near-collisions "
            f"{entry['near_collisions']}",
            file=log,
        )
    report["total_wall_s"] = total
    print(
        f"total wall, both laws: {total:.2f} s (target <= {TIME_TARGET:.0f} s: "
        f"{'met' if total <= TIME_TARGET else 'MISSED'})",
        file=log,
    )

    ok = True
    if not args.skip_reference:
        for law in LAWS:
            t0 = time.perf_counter()
            ref = simulate(
                mission,
                until=args.until,
                dt=args.reference_dt,
                method="euler",
                starts=starts,
                law=law,
            )
            wall = time.perf_counter() - t0
            e = ref.xi[:, -1]
            rel = np.abs(fast[law] - e) / np.maximum(e, FLOOR)
            within = int(np.count_nonzero(rel <= TOLERANCE))
            ok &= within == args.runs
            steps = args.until / args.reference_dt
            report["laws"][law]["reference"] = {
                "dt": args.reference_dt,
                "wall_s": wall,
                "run_steps_per_s": args.runs * steps / wall,
                "formation_error_mean": float(e.mean()),
                "relative_difference_max": float(rel.max()),
                "relative_difference_mean": float(rel.mean()),
                "mean_relative_difference": float(
                    abs(fast[law].mean() - e.mean()) / max(e.mean(), FLOOR)
                ),
                "runs_within_10_percent": within,
            }
            print(
                f"{law:11s} Euler dt={args.reference_dt:g}: wall {wall:.1f} s, "
                f"{args.runs * steps / wall:.3g} run·steps/s, final ||xi|| mean {e.mean():.4g} m; "
                f"fast vs Euler per run: max {100 * rel.max():.3f} %, "
                f"mean {100 * rel.mean():.3f} %, "
                f"{within}/{args.runs} within 10 %",
                file=log,
            )
        report["accuracy_met"] = bool(ok)
        print(
            f"accuracy target (every run within 10 % of Euler {args.reference_dt:g}): "
            f"{'met' if ok else 'MISSED'}",
            file=log,
        )
    if args.json:
        print(json.dumps(report))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
