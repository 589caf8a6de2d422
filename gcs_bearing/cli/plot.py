"""``gcs-bearing plot``: the paper-style figures of a run's log."""

from __future__ import annotations

from pathlib import Path

import typer

from gcs_bearing.cli.console import fail


def plot_command(
    log_dir: Path = typer.Argument(..., metavar="LOG_DIR", help="a `run --log` directory"),
    out_dir: Path | None = typer.Option(
        None, "--out", help="write the PNGs here (default: LOG_DIR)"
    ),
) -> None:
    """Paper-style figures from a run's log.

    Trajectories, ||xi_i(t)||, control inputs and snapshots.
    """
    from gcs_bearing.records.run import RecordError

    try:
        figures = record_figures(log_dir, out_dir)
    except (RecordError, ValueError) as exc:
        raise fail(str(exc)) from None
    typer.echo(f"figures in {out_dir or log_dir}: " + ", ".join(f.name for f in figures))


def record_figures(log_dir: Path, out_dir: Path | None = None) -> list[Path]:
    """Write the figures of the run record in ``log_dir`` (into ``out_dir`` if given).

    Raises RecordError for a missing or unreadable record, ValueError for one too short.
    """
    import numpy as np

    from gcs_bearing.records import plot
    from gcs_bearing.records.run import load_run

    rec = load_run(log_dir)
    if rec.t.size < 2:
        raise ValueError(f"{log_dir}: the run record holds {rec.t.size} tick(s); nothing to plot")
    ids = [int(i) for i in rec.ids]
    # Ticks where a position was unknown are carried forward so lines stay unbroken.
    p = rec.positions.copy()
    for k in range(1, p.shape[0]):
        bad = ~np.isfinite(p[k])
        p[k][bad] = p[k - 1][bad]
    return plot.simulation_figures(
        out_dir or log_dir,
        rec.t,
        p,
        rec.commands,
        rec.xi,
        rec.p_star,
        rec.edges,
        ids,
        rec.n_leaders,
        name=rec.mission,
    )
