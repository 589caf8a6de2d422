"""``gcs-bearing simulate``: the first-order model (6)/(29) offline, without MAVLink or a bus."""

from __future__ import annotations

import functools
import sys
from pathlib import Path
from typing import Any

import numpy as np
import typer

from gcs_bearing.cli.console import echo_warning, fail, fmt, mission_or_exit
from gcs_bearing.cli.laws import LAW_LABELS, check_law
from gcs_bearing.cli.options import mission_argument
from gcs_bearing.exit_codes import EXIT_INTERRUPTED
from gcs_bearing.mission import Mission

#: Integrators of `simulate --method` (gcs_bearing.offline.simulate.Method).
METHODS = ("auto", "implicit", "euler", "lsoda", "radau")


def simulate(
    mission_path: Path = mission_argument(),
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

    check_law(law)
    check_law(compare)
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
        integrate_law = functools.partial(
            _integrate,
            integrate,
            mission,
            json_out,
            until=until,
            dt=dt,
            method=method,
            starts=starts,
            delay=tau,
        )
        result = integrate_law(law=law, gain=gain, label=flown)
        other = None
        if compare is not None:
            other = integrate_law(law=compare, gain=compare_gain, label=compare)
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
        f"{out['mission']}: law {out['law']} {LAW_LABELS.get(out['law'], '')}, "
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
