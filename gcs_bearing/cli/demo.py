"""``gcs-bearing demo``: vehicle-sim as a child process and the coordinator, on one machine."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import typer

from gcs_bearing.cli.console import echo_warning, fail, fmt, mission_or_exit
from gcs_bearing.cli.plot import record_figures
from gcs_bearing.cli.run import finish_run, refusals_exit, refuse_unflyable
from gcs_bearing.exit_codes import EXIT_DONE, EXIT_LOST

DEMO_MISSION = Path("configs/case3-mavlink.yaml")


def demo(
    mission_path: Path = typer.Argument(
        DEMO_MISSION,
        metavar="[MISSION]",
        help="mission YAML file (default configs/case3-mavlink.yaml)",
    ),
    until: float = typer.Option(30.0, "--until", min=0.0, help="mission time to fly, s"),
    log_dir: Path = typer.Option(Path("runs/demo"), "--log", help="log and figures directory"),
    json_out: bool = typer.Option(
        False, "--json", help="print the summary as one JSON object on stdout"
    ),
    speed: float = typer.Option(
        1.0, "--speed", min=0.01, help="run vehicle-sim and the coordinator this much faster"
    ),
    seed: int = typer.Option(0, "--seed", help="vehicle-sim's random seed"),
    quiet: bool = typer.Option(False, "--quiet", help="log lines instead of the live table"),
) -> None:
    """The whole loop on one machine: vehicle-sim as a child process + the coordinator.

    Exits 0 only if the formation was reached (||xi|| below control.tolerance and staying there).
    """
    from gcs_bearing.fleet.launch import fly
    from gcs_bearing.records.run import RecordError

    mission = mission_or_exit(mission_path)
    refuse_unflyable(mission, mission_path, False)
    child = _start_vehicle_sim(mission_path, speed, seed)
    try:
        with refusals_exit():
            summary = fly(mission, until=until, speed=speed, log_dir=log_dir, quiet=quiet)
    finally:
        _stop_child(child)
    try:
        figures = record_figures(log_dir)
    except (RecordError, ValueError) as exc:
        echo_warning(f"no figures: {exc}")
        figures = []
    finish_run(summary, mission, json_out, log_dir, figures)
    if summary.exit_code != EXIT_DONE:
        raise fail(summary.reason, summary.exit_code)
    if summary.converged_at is None:
        raise fail(
            f"the formation was not reached: ||xi|| = {fmt(summary.formation_error, ' m')} "
            f"at t = {summary.t_end:.2f} s, tolerance {mission.control.tolerance:g} m",
            EXIT_LOST,
        )


def _start_vehicle_sim(mission_path: Path, speed: float, seed: int) -> subprocess.Popen[str]:
    """``vehicle-sim MISSION --speed X --seed S`` as a child; returns once it says it is ready."""
    import threading
    import time

    exe = Path(sys.executable).with_name("vehicle-sim")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "vehicle_sim.server"]
    cmd += [str(mission_path), "--speed", repr(float(speed)), "--seed", str(seed)]
    child = subprocess.Popen(
        cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    ready = threading.Event()

    def pump() -> None:  # forward the child's stderr, noting its ready line
        assert child.stderr is not None
        for line in child.stderr:
            if "ready" in line.lower():
                ready.set()
            sys.stderr.write(f"[vehicle-sim] {line}")
        ready.set()

    threading.Thread(target=pump, daemon=True).start()
    deadline = time.monotonic() + 20.0
    while not ready.wait(0.1):
        if child.poll() is not None or time.monotonic() > deadline:
            break
    if child.poll() is not None:
        raise fail(f"vehicle-sim exited with code {child.returncode} before it was ready")
    return child


def _stop_child(child: subprocess.Popen[str]) -> None:
    """Stop the child by its pid: SIGTERM, then SIGKILL after 5 s."""
    if child.poll() is None:
        child.terminate()
        try:
            child.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait(timeout=5.0)
