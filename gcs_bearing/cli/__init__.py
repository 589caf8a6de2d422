"""Command line: ``gcs-bearing check|simulate|run|agent|demo|plot``.

Exit codes (:mod:`gcs_bearing.exit_codes`): 0 done, 2 bad input, 3 a vehicle was lost or
failed, 130 interrupted. Results go to stdout (``--json``: one JSON object); logs and
progress go to stderr.

Each command is a module of this package; ``app`` lists them below in the order
``--help`` shows them.
"""

from __future__ import annotations

import typer

from gcs_bearing.cli import agent, check, demo, plot, run, simulate

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Bearing-only formation coordination for PX4/MAVLink drone teams.",
)


@app.callback()
def _root() -> None:
    """Bearing-only formation coordination for PX4/MAVLink drone teams."""


app.command()(agent.agent)
app.command()(check.check)
app.command()(simulate.simulate)
app.command()(run.run)
app.command("plot")(plot.plot_command)
app.command()(demo.demo)


def main() -> None:
    """The ``gcs-bearing`` console command."""
    app(prog_name="gcs-bearing")
