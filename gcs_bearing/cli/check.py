"""``gcs-bearing check``: a mission's paper quantities, bounds and conditions, offline."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

from gcs_bearing.cli.console import echo_warning, fail, mission_or_exit
from gcs_bearing.cli.laws import LAW_LABELS, check_law
from gcs_bearing.cli.options import mission_argument

if TYPE_CHECKING:
    from gcs_bearing.offline.checks import CheckReport


def check(
    mission_path: Path = mission_argument(),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object on stdout"),
    force: bool = typer.Option(
        False,
        "--force",
        help="accept a start that breaks (39), a negative bound or a loop predicted not to "
        "hold (as warnings)",
    ),
    until: float = typer.Option(
        60.0,
        "--until",
        help="horizon over which the bound R(t)/Q(t) is checked and the loop predicted, s",
    ),
    law: str | None = typer.Option(
        None, "--law", help="check for this law instead of protocol.law"
    ),
    gain: float | None = typer.Option(
        None, "--gain", help="check for this gain instead of protocol.gain"
    ),
    lag: float | None = typer.Option(
        None,
        "--lag",
        metavar="SECONDS",
        help="the vehicles' velocity response (first-order time constant) the held error is "
        "predicted for, s; default: a PX4 multicopter with PX4's default gains (0.65), or "
        "simulation.vehicle_model's response when the mission sets it",
    ),
    latency: float | None = typer.Option(
        None,
        "--latency",
        metavar="SECONDS",
        help="age of the positions the bearings are measured from (telemetry age and link), "
        "s; default: half a period of the position stream the coordinator requests plus 2 ms "
        "(0.007 for case 3)",
    ),
) -> None:
    """Validate a mission; print the paper's quantities and bounds for it.

    N, N_f, M, λ_min(B_ff), κ, c, S_0, the gain bounds (23)/(40), (39), ψ(ε), Ω, the
    sampled-loop rule and the held error predicted for a stated vehicle response (a loop
    predicted to limit-cycle is refused unless --force; docs/theory.md, What check predicts).
    """
    import json

    from gcs_bearing.offline.checks import check_mission

    check_law(law)
    if gain is not None and not gain > 0:
        raise fail(f"--gain must be positive, got {gain}")
    if not 0 < until < float("inf"):
        raise fail(f"--until must be a positive number of seconds, got {until}")
    if lag is not None and not 0 < lag < float("inf"):
        raise fail(f"--lag must be a positive number of seconds, got {lag}")
    if latency is not None and not 0 <= latency < float("inf"):
        raise fail(f"--latency must be a non-negative number of seconds, got {latency}")
    mission = mission_or_exit(mission_path)
    report = check_mission(
        mission, law=law, gain=gain, horizon=until, predict=True, lag=lag, latency=latency
    )
    if report.refusals and not force:
        for r in report.refusals[1:]:
            typer.echo(f"gcs-bearing: error: {mission_path}: {r}", err=True)
        raise fail(f"{mission_path}: {report.refusals[0]}")
    warnings = [f"(--force) {r}" for r in report.refusals] + list(report.warnings)
    for w in warnings:
        echo_warning(w)
    if json_out:
        data = report.to_dict()
        data["warnings"] = warnings
        data["forced"] = bool(report.refusals)
        typer.echo(json.dumps(data))
        return
    for line in _report_lines(report):
        typer.echo(line)


def _report_lines(report: CheckReport) -> list[str]:
    """The text form of ``check``'s report, one line a quantity or condition."""
    from gcs_bearing.offline.checks import COLLISION_FREE_LAWS

    b = report.bounds
    loop = report.loop
    yes = {True: "holds", False: "does NOT hold"}
    applies = {True: "", False: " (not this law's condition)"}
    period = 1.0 / loop.rate_hz
    lines = [
        (
            f"mission {report.mission}: law {report.law} {LAW_LABELS.get(report.law, '')}, "
            f"gain {report.gain:g}"
        ),
        f"  N = {b.n}, N_f = {b.n_followers}, M = {b.m}",
        f"  lambda_min(B_ff) = {b.lambda_min:.4f}   (> 0: the target formation is unique, Lemma 1)",
        (
            f"  kappa = {b.kappa:.4g} m, c = {b.c:.4g} m, S_0 = {b.s0:.4g} m, "
            f"||xi(0)|| = {b.xi0:.4g} m, ||H_bar|| = {b.hbar_norm:.4g}"
        ),
        (
            f"  bound on [0, {report.horizon:g}] s: min {report.bound_min:.4g} "
            f"(t = {report.bound_min_at:.3g} s), max {report.bound_max:.4g}"
        ),
        (
            f"  (23) k_f > 4 N N_f S_0/(lambda_min M c) = {b.kf_required:.4g}: "
            f"{yes[report.kf_holds]} for {report.gain:g}{applies[report.kf_applies]}"
        ),
        (
            f"  (40) Gamma >= 2 sqrt(N_f/lambda_min) = {b.gamma_required:.4g}: "
            f"{yes[report.gamma_holds]} for {report.gain:g}{applies[report.gamma_applies]}"
        ),
        (
            f"  (39) ||xi(0)|| <= (kappa - c)/sqrt(N_f) = {b.collision_free_limit:.4g}: "
            f"{yes[report.collision_free_holds]} (||xi(0)|| = {b.xi0:.4g})"
            f"{applies[report.law in COLLISION_FREE_LAWS]}"
        ),
        f"  Theorem 4: psi(epsilon) = {b.psi:.4g}, radius of Omega = "
        + (f"{b.omega_radius:.4g} m" if b.omega_radius != float("inf") else "unbounded (psi >= 1)"),
        (
            f"  sampled loop at {loop.rate_hz:g} Hz (lag {loop.lag:g} s): "
            f"g T = {loop.loop_gain * period:.3g}, "
            f"accepted up to {loop.limit * period:.3g}: {'ok' if loop.ok else 'TOO STIFF'}"
        ),
    ]
    if loop.layer is not None and loop.layer_min is not None:
        lines.append(
            f"    {loop.layer} = {loop.layer_value:g}; smallest accepted {loop.layer_min:.3g}, "
            f"linearly stable from {loop.layer_stable:.3g}"
        )
    p = report.prediction
    if p is not None:
        lines.append(
            f"  predicted held error at {p.rate_hz:g} Hz (vehicle lag {p.lag:.2f} s, latency "
            f"{p.latency:.3f} s): {p.held_error:.3g} m, {100 * min(p.saturated_share, 1.0):.0f} % "
            f"saturated: {'ok' if p.stable else p.verdict.upper()}"
        )
        cuts = (
            f"; the chatter guard lowered {p.gain_cuts} follower(s)' gain to {p.loop_gain:g}"
            if p.gain_cuts
            else ""
        )
        lines.append(
            f"    lag from {report.lag_source}; lead {p.lead:.2f} s, integral "
            f"{p.integral:.2f}/s; smallest distance {p.min_distance:.3g} m{cuts}"
        )
    lines += [f"  note: {n}" for n in report.notes]
    lines.append(
        f"  warnings: {len(report.warnings) + len(report.refusals)}"
        if (report.warnings or report.refusals)
        else "  no warnings"
    )
    return lines
