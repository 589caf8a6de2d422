"""Command line: ``gcs-bearing check|simulate|run|agent|demo|plot``.

Exit codes (:mod:`gcs_bearing.exit_codes`): 0 done, 2 bad input, 3 a vehicle was lost or
failed, 130 interrupted. Results go to stdout (``--json``: one JSON object); logs and
progress go to stderr.
"""

from __future__ import annotations

import sys
import typing
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import typer

from gcs_bearing.cli import demo, plot, run
from gcs_bearing.cli.console import echo_warning, fail, fmt, mission_or_exit
from gcs_bearing.exit_codes import EXIT_INTERRUPTED
from gcs_bearing.mission import Mission, Protocol

if TYPE_CHECKING:
    from gcs_bearing.offline.checks import CheckReport


app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Bearing-only formation coordination for PX4/MAVLink drone teams.",
)


@app.callback()
def _root() -> None:
    """Bearing-only formation coordination for PX4/MAVLink drone teams."""


@app.command()
def agent(
    mission_path: Path = typer.Argument(
        ..., metavar="MISSION", help="mission YAML file (the coordinator's own)"
    ),
    agent_id: str = typer.Option(
        ...,
        "--id",
        metavar="IDS",
        help="the follower(s) whose controllers this process runs: 3, or 2-151,160 "
        "(one process hosting many evaluates their laws together)",
    ),
    speed: float = typer.Option(
        1.0,
        "--speed",
        min=0.01,
        help="clock scale of a sped-up vehicle-sim run (bearing age limits shrink by it)",
    ),
    bus_listen: list[str] | None = typer.Option(
        None,
        "--bus-listen",
        metavar="ENDPOINT",
        help="zenoh endpoint(s) to listen on (default: none)",
    ),
    bus_connect: list[str] | None = typer.Option(
        None,
        "--bus-connect",
        metavar="ENDPOINT",
        help="zenoh endpoint(s) to connect to (default: the mission's "
        "bus.zenoh.listen and connect, where the coordinator is)",
    ),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="log every state change on stderr"),
) -> None:
    """Followers' controllers on the zenoh bus.

    Each takes <prefix>/bearings/I and publishes <prefix>/cmd/I.

    With the coordinator's own mission file the agent connects to the coordinator's endpoints
    instead of listening on them, so one file serves every process; --bus-connect points it
    at a coordinator on another machine.
    """
    import logging

    from gcs_bearing.bus.agent import run_agent
    from gcs_bearing.bus.session import BusError
    from gcs_bearing.fleet.peers import parse_owned

    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        stream=sys.stderr,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    mission = mission_or_exit(mission_path)
    z = mission.bus.zenoh
    listen = list(bus_listen or [])
    connect = list(bus_connect) if bus_connect else [*z.listen, *z.connect]
    try:
        mission = mission.with_endpoints(listen, connect)
    except ValueError as exc:
        raise fail(f"--bus-listen/--bus-connect: {exc}") from None
    try:
        ids = sorted(parse_owned(agent_id, [int(a.id) for a in mission.agents], option="--id"))
    except ValueError as exc:
        raise fail(f"{mission_path}: {exc}") from None
    try:
        code = run_agent(mission, ids, speed=speed)
    except ValueError as exc:
        raise fail(f"{mission_path}: --id {agent_id}: {exc}") from None
    except BusError as exc:
        raise fail(str(exc)) from None
    raise typer.Exit(code)


# --------------------------------------------------------------------------- check, simulate
# (offline tool: the paper's conditions, and the first-order model without MAVLink)

#: Integrators of `simulate --method` (gcs_bearing.offline.simulate.Method).
METHODS = ("auto", "implicit", "euler", "lsoda", "radau")
#: The law names a mission may use (protocol.law), from the schema itself.
LAW_NAMES: tuple[str, ...] = typing.get_args(Protocol.model_fields["law"].annotation)
_LAW_LABELS = {
    "fault_tolerant": "(9) regularised, delta",
    "fault_tolerant_literal": "(9) as written",
    "collision_free": "(37)",
    "continuous": "(51)+(52)",
    "baseline": "baseline [47]",
}


def _check_law(law: str | None) -> None:
    if law is not None and law not in LAW_NAMES:
        raise fail(f"--law: unknown law {law!r}; known: {', '.join(LAW_NAMES)}")


@app.command()
def check(
    mission_path: Path = typer.Argument(..., metavar="MISSION", help="mission YAML file"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object on stdout"),
    force: bool = typer.Option(
        False, "--force", help="accept a start that breaks (39) or a negative bound (as warnings)"
    ),
    until: float = typer.Option(
        60.0, "--until", help="horizon over which the bound R(t)/Q(t) is checked, s"
    ),
    law: str | None = typer.Option(
        None, "--law", help="check for this law instead of protocol.law"
    ),
    gain: float | None = typer.Option(
        None, "--gain", help="check for this gain instead of protocol.gain"
    ),
) -> None:
    """Validate a mission; print the paper's quantities and bounds for it.

    N, N_f, M, λ_min(B_ff), κ, c, S_0, the gain bounds (23)/(40), (39), ψ(ε), Ω and the
    sampled-loop rule.
    """
    import json

    from gcs_bearing.offline.checks import check_mission

    _check_law(law)
    if gain is not None and not gain > 0:
        raise fail(f"--gain must be positive, got {gain}")
    if not 0 < until < float("inf"):
        raise fail(f"--until must be a positive number of seconds, got {until}")
    mission = mission_or_exit(mission_path)
    report = check_mission(mission, law=law, gain=gain, horizon=until)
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
    for line in _check_lines(report):
        typer.echo(line)


def _check_lines(report: CheckReport) -> list[str]:
    from gcs_bearing.offline.checks import COLLISION_FREE_LAWS

    b = report.bounds
    loop = report.loop
    yes = {True: "holds", False: "does NOT hold"}
    applies = {True: "", False: " (not this law's condition)"}
    period = 1.0 / loop.rate_hz
    lines = [
        (
            f"mission {report.mission}: law {report.law} {_LAW_LABELS.get(report.law, '')}, "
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
    lines += [f"  note: {n}" for n in report.notes]
    lines.append(
        f"  warnings: {len(report.warnings) + len(report.refusals)}"
        if (report.warnings or report.refusals)
        else "  no warnings"
    )
    return lines


@app.command()
def simulate(
    mission_path: Path = typer.Argument(..., metavar="MISSION", help="mission YAML file"),
    until: float = typer.Option(20.0, "--until", help="end time, s"),
    dt: float | None = typer.Option(
        None, "--dt", help="fixed step, s (default: 0.01 for implicit, 1e-4 for euler)"
    ),
    method: str = typer.Option(
        "auto",
        "--method",
        help="auto | implicit | euler | lsoda | radau (auto: the simulator's choice, the linearly "
        "implicit fixed step; euler for the literal (9))",
    ),
    runs: int | None = typer.Option(
        None,
        "--runs",
        min=1,
        help="K runs from random follower starts in simulation.initial_box (Fig. 11)",
    ),
    seed: int = typer.Option(0, "--seed", help="random seed of --runs"),
    delay: list[float] | None = typer.Option(
        None,
        "--delay",
        help="tau of phi_i(p(t - tau)), s (overrides simulation.delay); "
        "repeat it (--delay 0.5 --delay 1.5 ...) "
        "for one run per tau from the mission's start (Fig. 6)",
    ),
    gain: float | None = typer.Option(
        None, "--gain", help="override protocol.gain (k_f, Gamma or k)"
    ),
    law: str | None = typer.Option(None, "--law", help="override protocol.law"),
    compare: str | None = typer.Option(
        None, "--compare", help="also fly this law from the same starts (e.g. baseline, Fig. 11)"
    ),
    compare_gain: float | None = typer.Option(
        None,
        "--compare-gain",
        help="gain of the --compare law (default for baseline: the gain of the flown law's "
        "sum-of-zeta term, 1 for (37)/(51), k_f for (9); otherwise protocol.gain)",
    ),
    json_out: bool = typer.Option(
        False, "--json", help="print one JSON object on stdout, nothing else"
    ),
    plot_dir: Path | None = typer.Option(
        None, "--plot", help="write the paper-style figures (PNG) into this directory"
    ),
) -> None:
    """Fast offline run of the first-order model (6)/(29): no MAVLink, no bus."""
    import json

    from gcs_bearing.offline.checks import LITERAL_WARNING
    from gcs_bearing.offline.simulate import random_starts, summary
    from gcs_bearing.offline.simulate import simulate as integrate

    _check_law(law)
    _check_law(compare)
    if method not in METHODS:
        raise fail(f"--method: expected {', '.join(METHODS)}, got {method!r}")
    for name, value in (("--gain", gain), ("--compare-gain", compare_gain)):
        if value is not None and not value > 0:
            raise fail(f"{name} must be positive, got {value}")
    mission = mission_or_exit(mission_path)
    flown = law or mission.protocol.law
    if compare is not None and compare_gain is None:
        compare_gain = _compare_gain(
            flown, compare, gain if gain is not None else mission.protocol.gain
        )
    warnings = [LITERAL_WARNING] if "fault_tolerant_literal" in (flown, compare) else []
    for w in warnings:
        echo_warning(w)
    delays = list(delay or [])
    if len(delays) > 1 and runs is not None:
        raise fail("--runs and several --delay values: give one or the other")
    tau: float | list[float] | None = delays[0] if len(delays) == 1 else (delays or None)
    try:
        if runs is not None:
            starts = random_starts(mission, runs, seed)
        elif len(delays) > 1:  # Fig. 6: the same start, one run per delay
            starts = np.repeat(mission.geometry().p0[None], len(delays), axis=0)
        else:
            starts = None
        result = _integrate(
            integrate,
            mission,
            json_out,
            until=until,
            dt=dt,
            method=method,
            starts=starts,
            law=law,
            gain=gain,
            delay=tau,
            label=flown,
        )
        other = None
        if compare is not None:
            other = _integrate(
                integrate,
                mission,
                json_out,
                until=until,
                dt=dt,
                method=method,
                starts=starts,
                law=compare,
                gain=compare_gain,
                delay=tau,
                label=compare,
            )
    except KeyboardInterrupt:
        raise fail("interrupted", EXIT_INTERRUPTED) from None
    except ValueError as exc:  # SimulationError, UnknownLawError: bad arguments
        raise fail(f"{mission_path}: {exc}") from None
    out = summary(mission, result, flown)
    if runs is not None and "runs" not in out:  # one requested run still reports its list
        out.update(
            runs=[
                {
                    "formation_error": out["formation_error"],
                    "min_distance": out["min_distance"],
                    "converged_at": out["converged_at"],
                }
            ],
            formation_error_mean=out["formation_error"],
            formation_error_max=out["formation_error"],
        )
    if len(delays) > 1:
        for entry, value in zip(out["runs"], delays, strict=True):
            entry["delay"] = value
    if other is not None:
        out["compare"] = summary(mission, other, compare)
        out["compare"]["gain"] = compare_gain
    if warnings:
        out["warnings"] = warnings
    figures = (
        _simulation_plots(
            mission, result, other, compare, plot_dir, delays if len(delays) > 1 else None
        )
        if plot_dir is not None
        else []
    )
    if figures:
        out["figures"] = [str(f) for f in figures]
    if json_out:
        typer.echo(json.dumps(out))
        return
    for line in _summary_lines(out):
        typer.echo(line)
    if "compare" in out:
        typer.echo(f"compared with law {compare} (gain {compare_gain:g}), same starts:")
        for line in _summary_lines(out["compare"])[1:]:
            typer.echo(line)
    if figures:
        typer.echo(f"figures in {plot_dir}: " + ", ".join(f.name for f in figures))


def _compare_gain(flown: str, compare: str, flown_gain: float) -> float:
    """The --compare law's default gain: for the baseline u_i = k Σ ζ_ij, the same k as the
    Σ ζ_ij term of the flown law (1 in (37)/(51), k_f in (9)), so that the comparison removes
    exactly the compensation term (Fig. 11); for any other law, the flown gain."""
    if compare == "baseline" and flown in ("collision_free", "continuous"):
        return 1.0
    return float(flown_gain)


def _integrate(
    integrate: Any, mission: Mission, quiet: bool, *, label: str, until: float, **kwargs: Any
) -> Any:
    """Run the simulator, with a rich progress bar on stderr when stderr is a terminal."""
    if quiet or not sys.stderr.isatty():
        return integrate(mission, until=until, **kwargs)
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn(f"simulating {mission.name} ({label})"),
        BarColumn(),
        TextColumn("{task.completed:.1f}/{task.total:g} s"),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        transient=True,
    ) as bar:
        task = bar.add_task("sim", total=until)
        result = integrate(
            mission, until=until, progress=lambda t: bar.update(task, completed=t), **kwargs
        )
        bar.update(task, completed=until)
    return result


def _summary_lines(out: dict[str, Any]) -> list[str]:
    k = len(out["runs"]) if "runs" in out else 1
    head = (
        f"{out['mission']}: law {out['law']} {_LAW_LABELS.get(out['law'], '')}, "
        f"{k} run{'s' if k > 1 else ''} to t = {out['t_end']:g} s, method {out['method']}"
        + (f" dt {out['dt']:g}" if out.get("dt") else "")
        + (f", delay {out['delay']} s" if "delay" in out else "")
    )
    lines = [head]
    worst = " (worst run)" if k > 1 else ""
    lines += [
        (
            f"  formation error ||xi(T)||{worst}: {fmt(out['formation_error'], ' m')}"
            f"   (largest follower {fmt(out['max_follower_error'], ' m')})"
        ),
        f"  converged (stays below tolerance) at: {fmt(out['converged_at'], ' s')}",
        f"  min distance between agents: {fmt(out['min_distance'], ' m')}",
        f"  max command ||u_i||: {fmt(out['max_command'], ' m/s')}",
    ]
    if k > 1 and isinstance(out.get("delay"), list):
        for entry in out["runs"]:
            lines.append(
                f"    tau = {entry.get('delay', '?')} s: "
                f"||xi(T)|| {fmt(entry['formation_error'], ' m')}, "
                f"converged at {fmt(entry['converged_at'], ' s')}, "
                f"min distance {fmt(entry['min_distance'], ' m')}"
            )
    if k > 1:
        lines.append(
            f"  over {k} runs: mean ||xi(T)|| {fmt(out['formation_error_mean'], ' m')}, "
            f"max {fmt(out['formation_error_max'], ' m')}"
            + (f", converged {out['converged_runs']}/{k}" if "converged_runs" in out else "")
            + (
                f", near collisions (< {out['collision_margin']:.3g} m) {out['near_collisions']}"
                if "near_collisions" in out
                else ""
            )
        )
    return lines


def _simulation_plots(
    mission: Mission,
    result: Any,
    other: Any,
    compare: str | None,
    directory: Path,
    delays: list[float] | None = None,
) -> list[Path]:
    from gcs_bearing.records import plot

    geo = mission.geometry()
    ids = [int(i) for i in geo.ids]
    figures = plot.simulation_figures(
        directory,
        result.t,
        result.p[0],
        result.u[0],
        result.xi_per[0],
        geo.p_star,
        geo.edges,
        ids,
        geo.n_leaders,
        name=mission.name,
    )
    if delays is not None:
        figures.append(
            plot.error_panels(
                directory / "errors_by_delay.png",
                result.t,
                result.xi_per,
                ids[geo.n_leaders :],
                [f"tau = {v:g} s" for v in delays],
                title=f"{mission.name}: formation error per follower",
            )
        )
    if (result.runs > 1 and delays is None) or other is not None:
        figures.append(
            plot.monte_carlo(
                directory / "montecarlo.png",
                result.t,
                result.xi,
                label=result.law or mission.protocol.law,
                compare=None if other is None else other.xi,
                compare_label=compare or "",
                title=(
                    f"{mission.name}: ||xi(t)|| over "
                    f"{result.runs} run{'s' if result.runs > 1 else ''}"
                ),
            )
        )
    return figures


app.command()(run.run)
app.command("plot")(plot.plot_command)
app.command()(demo.demo)


def main() -> None:
    """The ``gcs-bearing`` console command."""
    app(prog_name="gcs-bearing")
