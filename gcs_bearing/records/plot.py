"""Paper-style figures (Figs. 4–11) from plain arrays, written as PNG files.

Every function takes arrays and a path, never a simulation or run object, so the
offline simulator and the coordinator's run record draw the same pictures.
Shapes (agents in mission order, leaders first):

- ``t``       ``(T,)``          sample times, s
- ``p``       ``(T, N, d)``     positions, m (d = 2 or 3)
- ``u``       ``(T, N_f, d)``   followers' velocity commands, m/s
- ``xi_per``  ``(T, N_f)``      ‖ξ_i(t)‖ per follower, m
- ``xi``      ``(K, T)``        fleet ‖ξ(t)‖ of K runs, m
- ``p_star``  ``(N, d)``        targets; ``edges`` ``(M, 2)`` zero-based; ``ids`` ``(N,)``

matplotlib runs with the Agg backend (no display needed).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

__all__ = [
    "control_inputs",
    "error_panels",
    "follower_errors",
    "monte_carlo",
    "simulation_figures",
    "snapshots",
    "trajectories",
]

_LEADER = {"marker": "*", "color": "red", "s": 160, "zorder": 5}
_DPI = 110


def _save(fig: Figure, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI, bbox_inches="tight")
    plt.close(fig)
    return path


def _axes(d: int) -> tuple[Figure, Any]:
    """A figure with one 2D or 3D axes (typed Any: the 3D axes take a third coordinate)."""
    fig = plt.figure(figsize=(6.4, 5.4))
    ax: Any = fig.add_subplot(projection="3d") if d == 3 else fig.add_subplot()
    if d == 2:
        ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if d == 3:
        ax.set_zlabel("z (m)")
    return fig, ax


def _draw_formation(
    ax: Any, q: np.ndarray, edges: np.ndarray, n_leaders: int, style: dict[str, object]
) -> None:
    """Edges of the sensing graph at positions ``q (N, d)``, leaders as red stars."""
    for i, j in np.asarray(edges, dtype=int).reshape(-1, 2):
        ax.plot(*(q[[i, j]].T), **style)
    ax.scatter(*(q[:n_leaders].T), **_LEADER)


def trajectories(
    path: Path,
    p: np.ndarray,
    p_star: np.ndarray,
    edges: np.ndarray,
    ids: Sequence[int],
    n_leaders: int,
    title: str = "",
) -> Path:
    """Fig. 4: every follower's path (dashed), its start (circle), the target formation."""
    p = np.asarray(p, dtype=float)
    d = p.shape[-1]
    fig, ax = _axes(d)
    _draw_formation(ax, np.asarray(p_star), edges, n_leaders, {"color": "0.6", "lw": 1.0})
    for k in range(n_leaders, p.shape[1]):
        (line,) = ax.plot(*(p[:, k].T), "--", lw=1.2, label=f"agent {ids[k]}")
        ax.scatter(*(p[0, k][:, None]), color=line.get_color(), marker="o", s=25)
        ax.scatter(*(np.asarray(p_star)[k][:, None]), color=line.get_color(), marker="x", s=40)
    ax.set_title(title or "Follower trajectories (o start, x target, * leaders)")
    ax.legend(fontsize=7, loc="best", ncols=2)
    return _save(fig, path)


def follower_errors(
    path: Path,
    t: np.ndarray,
    xi_per: np.ndarray,
    follower_ids: Sequence[int],
    title: str = "",
    log: bool = True,
) -> Path:
    """Figs. 5, 6, 9: ‖ξ_i(t)‖ of each follower against time."""
    xi_per = np.asarray(xi_per, dtype=float)
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for k, agent in enumerate(follower_ids):
        ax.plot(t, xi_per[:, k], lw=1.2, label=f"agent {agent}")
    if log and np.all(xi_per[np.isfinite(xi_per)] > 0):
        ax.set_yscale("log")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$\|\xi_i(t)\|$ (m)")
    ax.set_title(title or "Formation error per follower")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncols=2)
    return _save(fig, path)


def control_inputs(
    path: Path, t: np.ndarray, u: np.ndarray, follower_ids: Sequence[int], title: str = ""
) -> Path:
    """Fig. 8: each follower's command u_i along each axis (one panel per axis)."""
    u = np.asarray(u, dtype=float)
    d = u.shape[-1]
    fig, axes = plt.subplots(d, 1, figsize=(6.4, 2.4 * d), sharex=True, squeeze=False)
    for axis in range(d):
        ax = axes[axis, 0]
        for k, agent in enumerate(follower_ids):
            ax.plot(t, u[:, k, axis], lw=1.0, label=f"agent {agent}")
        ax.set_ylabel(f"$u_{{i,{'xyz'[axis]}}}$ (m/s)")
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_title(title or "Control inputs")
    axes[0, 0].legend(fontsize=7, ncols=2)
    axes[-1, 0].set_xlabel("t (s)")
    return _save(fig, path)


def snapshots(
    path: Path,
    t: np.ndarray,
    p: np.ndarray,
    p_star: np.ndarray,
    edges: np.ndarray,
    ids: Sequence[int],
    n_leaders: int,
    times: Sequence[float] = (0.0, 2.0, 5.0, 10.0),
    title: str = "",
) -> Path:
    """Fig. 7: the formation (agents and sensing edges) at a few instants."""
    t = np.asarray(t, dtype=float)
    p = np.asarray(p, dtype=float)
    d = p.shape[-1]
    shown = [s for s in times if s <= t[-1] + 1e-9] or [float(t[-1])]
    fig = plt.figure(figsize=(3.4 * len(shown), 3.6))
    for n, when in enumerate(shown):
        k = int(np.argmin(np.abs(t - when)))
        ax: Any = fig.add_subplot(1, len(shown), n + 1, **({"projection": "3d"} if d == 3 else {}))
        _draw_formation(
            ax, np.asarray(p_star), edges, n_leaders, {"color": "0.8", "lw": 0.8, "ls": ":"}
        )
        _draw_formation(ax, p[k], edges, n_leaders, {"color": "tab:blue", "lw": 1.0})
        ax.scatter(*(p[k, n_leaders:].T), color="tab:green", s=30, zorder=4)
        for a in range(n_leaders, p.shape[1]):
            ax.text(*p[k, a], str(ids[a]), fontsize=7)
        if d == 2:
            ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"t = {t[k]:g} s", fontsize=9)
    fig.suptitle(title or "Formation snapshots (dotted: target)")
    return _save(fig, path)


def error_panels(
    path: Path,
    t: np.ndarray,
    xi_per: np.ndarray,
    follower_ids: Sequence[int],
    labels: Sequence[str],
    title: str = "",
) -> Path:
    """Fig. 6: ‖ξ_i(t)‖ per follower, one panel per run ``xi_per (K, T, N_f)`` (e.g. per
    delay τ)."""
    xi_per = np.asarray(xi_per, dtype=float)
    k = xi_per.shape[0]
    cols = 2 if k > 1 else 1
    rows = (k + cols - 1) // cols
    fig, axes = plt.subplots(
        rows, cols, figsize=(5.2 * cols, 3.2 * rows), sharex=True, squeeze=False
    )
    for n in range(rows * cols):
        ax = axes[n // cols, n % cols]
        if n >= k:
            ax.set_visible(False)
            continue
        for j, agent in enumerate(follower_ids):
            ax.plot(t, xi_per[n, :, j], lw=1.0, label=f"agent {agent}")
        positive = xi_per[n][np.isfinite(xi_per[n])]
        if positive.size and np.all(positive > 0):
            ax.set_yscale("log")
        ax.set_title(f"({chr(ord('a') + n)}) {labels[n]}", fontsize=9)
        ax.set_ylabel(r"$\|\xi_i\|$ (m)")
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=6, ncols=2)
    fig.suptitle(title or "Formation error per follower")
    return _save(fig, path)


def monte_carlo(
    path: Path,
    t: np.ndarray,
    xi: np.ndarray,
    label: str = "proposed",
    compare: np.ndarray | None = None,
    compare_label: str = "baseline",
    title: str = "",
) -> Path:
    """Fig. 11: mean ‖ξ(t)‖ over K runs with the min–max band, optionally against a second law."""
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    series = [(np.asarray(xi, dtype=float), label, "tab:red")]
    if compare is not None:
        series.append((np.asarray(compare, dtype=float), compare_label, "tab:blue"))
    for runs, name, color in series:
        ax.fill_between(
            t,
            runs.min(axis=0),
            runs.max(axis=0),
            color=color,
            alpha=0.25,
            label=f"{name}: min-max of {runs.shape[0]} runs",
        )
        ax.plot(t, runs.mean(axis=0), color=color, lw=1.6, label=f"{name}: mean")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$\|\xi(t)\|$ (m)")
    ax.set_title(title or "Monte Carlo formation error")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def simulation_figures(
    directory: Path,
    t: np.ndarray,
    p: np.ndarray,
    u: np.ndarray,
    xi_per: np.ndarray,
    p_star: np.ndarray,
    edges: np.ndarray,
    ids: Sequence[int],
    n_leaders: int,
    name: str = "",
    snapshot_times: Sequence[float] = (0.0, 2.0, 5.0, 10.0),
) -> list[Path]:
    """One run's figures into ``directory``: trajectories, errors, inputs, snapshots.

    Returns the paths written: ``trajectories.png`` (Fig. 4), ``errors.png``
    (Figs. 5/6/9), ``inputs.png`` (Fig. 8), ``snapshots.png`` (Fig. 7).
    """
    directory = Path(directory)
    followers = [int(i) for i in ids[n_leaders:]]
    prefix = f"{name}: " if name else ""
    return [
        trajectories(
            directory / "trajectories.png",
            p,
            p_star,
            edges,
            ids,
            n_leaders,
            f"{prefix}follower trajectories",
        ),
        follower_errors(
            directory / "errors.png", t, xi_per, followers, f"{prefix}formation error per follower"
        ),
        control_inputs(directory / "inputs.png", t, u, followers, f"{prefix}control inputs"),
        snapshots(
            directory / "snapshots.png",
            t,
            p,
            p_star,
            edges,
            ids,
            n_leaders,
            snapshot_times,
            f"{prefix}formation snapshots",
        ),
    ]
