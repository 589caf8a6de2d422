"""The plant of the offline world: model (6)/(29) of one mission, and its bearing sensor.

    ṗ_i(t) = sat(u_i(t)) + f_i(t) + φ_i(p_i(t − τ)),   i ∈ V_f        (6)/(29)

Leaders are held at their targets and get no φ or f. The commands u_i come from
:mod:`gcs_bearing.control.laws` fed with bearings only: :class:`Plant` turns the
followers' positions into β_ij (the offline bearing sensor), asks the law for
sat(u_i) and adds the forcing of the mission's ``simulation`` section.

Every method takes a batch of states ``(..., N_f, d)`` (K runs, and for
:meth:`Plant.commands` T samples of each), so the integrators of
:mod:`gcs_bearing.offline.integrators` step all runs at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs_bearing.control import formation
from gcs_bearing.control.laws import Law, make_law, saturate
from gcs_bearing.mission import Geometry, Mission, VectorExpression

__all__ = ["Plant"]

#: Largest edge weight the implicit step's Jacobian uses (the literal (9)'s R/‖ζ‖² is unbounded).
_GAIN_CAP = 1.0e12


@dataclass(frozen=True, slots=True)
class Plant:
    """Model (6)/(29) of one mission: the bearing sensor, the law and the forcing."""

    geometry: Geometry  # the formation: targets, ids, leaders first
    leaders: np.ndarray  # (N_l, d) fixed leader positions (their targets)
    owner: np.ndarray  # (E,) follower index of the sensing end i
    head: np.ndarray  # (E,) agent index of the sensed end j
    beta_star: np.ndarray  # (E, d)
    ids: np.ndarray  # (N_f,) follower agent ids, float (for i in expressions)
    drift: VectorExpression | None  # φ_i
    fault: VectorExpression | None  # f_i
    law: Law
    max_speed: float | None
    edge_to_owner: np.ndarray  # (N_f, E) one-hot: Σ_{j ∈ N_i} as a matrix product
    pattern: np.ndarray  # (E, N_f·N_f) where edge e enters ∂u/∂x: −1 at (i, i), +1 at (i, j)

    @classmethod
    def for_mission(
        cls, mission: Mission, *, law: str | None, gain: float | None, max_speed: float | None
    ) -> Plant:
        """The plant of ``mission`` flying ``law``/``gain`` (None: the protocol's), with the
        saturation ``max_speed`` (None: no limit)."""
        geo = mission.geometry()
        pairs, owner = formation.follower_edges(geo.edges, geo.n_leaders)
        beta_star = formation.bearings(geo.p_star, pairs)
        n_f = geo.n_followers
        owner = np.asarray(owner, dtype=np.intp)
        head_f = np.asarray(pairs[:, 1], dtype=np.intp) - geo.n_leaders
        E = owner.shape[0]
        edge_to_owner = np.zeros((n_f, E))
        edge_to_owner[owner, np.arange(E)] = 1.0
        pattern = np.zeros((E, n_f, n_f))
        pattern[np.arange(E), owner, owner] -= 1.0
        lf = head_f >= 0
        pattern[np.arange(E)[lf], owner[lf], head_f[lf]] += 1.0
        return cls(
            geometry=geo,
            edge_to_owner=edge_to_owner,
            pattern=pattern.reshape(E, n_f * n_f),
            leaders=np.array(geo.p_star[: geo.n_leaders], dtype=float),
            owner=np.asarray(owner, dtype=np.intp),
            head=np.asarray(pairs[:, 1], dtype=np.intp),
            beta_star=beta_star,
            ids=np.asarray(geo.ids[geo.n_leaders :], dtype=float),
            drift=mission.simulation.drift(),
            fault=mission.simulation.actuator_fault(),
            law=make_law(mission.protocol, law=law, gain=gain),
            max_speed=max_speed,
        )

    def bounds(self, t: np.ndarray) -> np.ndarray:
        """The law's R(t)/Q(t) at many times ``t`` at once (same shape as ``t``)."""
        if callable(self.law.bound):
            values = np.asarray(self.law.bound(t), dtype=float)  # type: ignore[arg-type]
            return np.broadcast_to(values, t.shape)
        return np.full(t.shape, float(self.law.bound))

    def positions(self, x: np.ndarray) -> np.ndarray:
        """All agents ``(..., N, d)`` from the followers' state ``(..., N_f, d)``."""
        lead = np.broadcast_to(self.leaders, x.shape[:-2] + self.leaders.shape)
        return np.concatenate([lead, x], axis=-2)

    def bearings(self, x: np.ndarray) -> np.ndarray:
        """The bearing sensor: β_ij ``(..., E, d)`` from the followers' state."""
        p = self.positions(x)
        eta = p[..., self.head, :] - x[..., self.owner, :]
        with np.errstate(invalid="ignore", divide="ignore"):
            beta: np.ndarray = eta / np.sqrt((eta * eta).sum(axis=-1, keepdims=True))
        return beta

    def command(self, x: np.ndarray, t: float, bound: float) -> np.ndarray:
        """sat(u_i) ``(..., N_f, d)``; the law sees bearings only."""
        n_followers = self.geometry.n_followers
        u = self.law.commands(self.bearings(x), self.beta_star, self.owner, n_followers, bound)
        return saturate(u, self.max_speed)

    def commands(self, x: np.ndarray, bounds: np.ndarray) -> np.ndarray:
        """sat(u) for many states at once.

        ``x (..., T, N_f, d)``, ``bounds (T,)`` -> ``(..., T, N_f, d)``.

        Uses the edge weights of :meth:`Law.weights` (u_i = Σ_j g_ij ζ_ij, the
        same commands as the law functions, checked by the tests) so that the
        bound may differ per sample.
        """
        zeta = self.bearings(x) - self.beta_star
        zn = np.sqrt((zeta * zeta).sum(axis=-1))
        g = self.law.weights(zn, np.asarray(bounds, dtype=float)[:, None])
        return saturate(self.edge_to_owner @ (g[..., None] * zeta), self.max_speed)

    def implicit_increment(
        self, x: np.ndarray, t: float, bound: float, forced: np.ndarray | float, dt: float
    ) -> np.ndarray:
        """One linearly implicit (Rosenbrock–W, first order) step: Δx = dt (I − dt W)⁻¹ F(x).

        F(x) = sat(u) + forcing. W approximates ∂ sat(u)/∂x with the edge weights
        frozen: every law is u_i = Σ_j g_ij ζ_ij (:meth:`Law.weights`) and
        ∂ζ_ij/∂p_i = −P_{β_ij}/‖η_ij‖, ∂ζ_ij/∂p_j = +P_{β_ij}/‖η_ij‖, so
        W = Σ_e g_e P_e/‖η_e‖ scattered on the (i, i) and (i, j) blocks, rows
        scaled by the saturation factor v_max/‖u_i‖. (Not the exact ∂ sat/∂u =
        (v_max/‖u‖)(I − û ûᵀ): with it a saturated follower steps v_max·dt along û
        undamped and chatters across the thin layer; the scaled W damps it, at the
        price of a slower saturated approach — case 3 at 5 m/s first reaches
        ‖ξ‖ < 0.05 at 0.32 s with dt = 0.01, 0.27 s with dt = 1e-3, 0.26 s with
        Euler 1e-4; the final error agrees.) Inside the (52) layer g is constant and
        W is the exact Jacobian of the law; elsewhere any W keeps the step
        consistent, and this one is negative semidefinite, so the stiff
        boundary-layer gain ΓQ/ε is damped instead of making the step chatter.
        """
        K, nf, d = x.shape
        p = self.positions(x)
        eta = p[:, self.head, :] - x[:, self.owner, :]
        with np.errstate(invalid="ignore", divide="ignore"):
            r = np.sqrt(np.einsum("kex,kex->ke", eta, eta))
            beta = eta / r[..., None]
            zeta = beta - self.beta_star
            zn = np.sqrt(np.einsum("kex,kex->ke", zeta, zeta))
            g = self.law.weights(zn, bound)
            u = self.edge_to_owner @ (g[..., None] * zeta)
            un = np.sqrt(np.einsum("kix,kix->ki", u, u))
            if self.max_speed is None:
                scale = np.ones_like(un)
            else:
                scale = np.where(un > self.max_speed, self.max_speed / un, 1.0)
            ok = np.isfinite(u).all(axis=-1) & np.isfinite(scale)
            scale = np.where(ok, scale, 0.0)
            u = np.where(ok[..., None], u, 0.0) * scale[..., None]
            # Capped so that dt·W stays representable where R/‖ζ‖² (literal (9)) explodes.
            A = (np.minimum(g, _GAIN_CAP) / r)[..., None, None] * (
                np.eye(d) - beta[..., :, None] * beta[..., None, :]
            )
            A = np.where(np.isfinite(A), A, 0.0)
        Jb = A.reshape(K, -1, d * d).transpose(0, 2, 1) @ self.pattern  # (K, d·d, N_f·N_f)
        J = Jb.reshape(K, d, d, nf, nf).transpose(0, 3, 1, 4, 2)  # (K, N_f, d, N_f, d)
        J = J * scale[:, :, None, None, None]
        M = np.eye(nf * d) - dt * J.reshape(K, nf * d, nf * d)
        F = (u + forced).reshape(K, nf * d, 1)
        return dt * np.linalg.solve(M, F).reshape(K, nf, d)

    def forcing(
        self,
        t: float | np.ndarray,
        x_now: np.ndarray,
        x_delayed: np.ndarray,
        *,
        drift: bool = True,
        fault: bool = True,
    ) -> np.ndarray | float:
        """f_i(t, p_i(t)) + φ_i(p_i(t − τ)), ``(..., N_f, d)`` (0.0 when neither is set)."""
        out: np.ndarray | float = 0.0
        if fault and self.fault is not None:
            out = out + self.fault(t, self.ids, x_now)
        if drift and self.drift is not None:
            out = out + self.drift(t, self.ids, x_delayed)
        return out
