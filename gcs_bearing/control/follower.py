"""The followers' controllers: each sees its own bearings, never a position.

A follower i's controller knows its id, its neighbours j ∈ N_i, their target bearings
β*_ij and its law; it is handed the measured β_ij of its own edges and the mission
time, and answers with its velocity command u_i. That is what makes the protocols
distributed: the same controller runs in the coordinator, in a ``gcs-bearing agent``
on another machine, or batched with others.

Rows: the coordinator measures every follower edge in :func:`formation.follower_edges`
order (grouped by follower). A :class:`FollowerLayout` names which followers' rows a set
of controllers serves and where each follower's rows start; :class:`BearingRows` and
:class:`CommandRows` are one tick's arrays in that layout.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from gcs_bearing.control import formation
from gcs_bearing.control.laws import EdgeSum, Law, make_law

if TYPE_CHECKING:
    from gcs_bearing.mission import Mission

__all__ = [
    "BatchedControllers",
    "BearingRows",
    "BoundMemo",
    "Command",
    "CommandRows",
    "FollowerBearings",
    "FollowerController",
    "FollowerLayout",
    "make_controllers",
]


@dataclass(frozen=True, slots=True)
class FollowerLayout:
    """The followers of a set of bearing rows and where each one's rows are.

    ``followers`` ``(F,)`` agent ids; ``neighbours[k]`` the ids j ∈ N_i of follower k, in
    row order; follower k's rows are ``starts[k] : starts[k] + len(neighbours[k])``.
    """

    followers: tuple[int, ...]
    neighbours: tuple[tuple[int, ...], ...]
    starts: NDArray[np.intp] = field(init=False, repr=False, compare=False)  # (F,)
    owner: NDArray[np.intp] = field(
        init=False, repr=False, compare=False
    )  # (E,) follower index of each row

    def __post_init__(self) -> None:
        degree = [len(nb) for nb in self.neighbours]
        if len(degree) != len(self.followers):
            raise ValueError("a layout needs one neighbour tuple per follower")
        starts = (
            np.concatenate(([0], np.cumsum(degree)[:-1])).astype(np.intp)
            if degree
            else np.zeros(0, np.intp)
        )
        owner = np.repeat(np.arange(len(degree), dtype=np.intp), degree)
        for array in (starts, owner):
            array.setflags(write=False)
        object.__setattr__(self, "starts", starts)
        object.__setattr__(self, "owner", owner)

    @classmethod
    def of_mission(
        cls, mission: Mission, followers: Collection[int] | None = None
    ) -> FollowerLayout:
        """The mission's follower edges (all followers, or only ``followers``), in row order."""
        geo = mission.geometry()
        pairs, _ = formation.follower_edges(geo.edges, geo.n_leaders)
        ids = [int(i) for i in geo.ids]
        out: dict[int, list[int]] = {}
        for i, j in pairs.tolist():
            out.setdefault(ids[i], []).append(ids[j])
        keep = out if followers is None else {f: nb for f, nb in out.items() if f in followers}
        return cls(tuple(keep), tuple(tuple(nb) for nb in keep.values()))

    @property
    def n_rows(self) -> int:
        return int(self.owner.shape[0])

    def rows_of(self, k: int) -> slice:
        """Follower k's rows."""
        start = int(self.starts[k])
        return slice(start, start + len(self.neighbours[k]))

    def split(self, rows: BearingRows) -> list[FollowerBearings]:
        """Each follower's own bearings of ``rows``, stamped with its oldest row's stamp."""
        stamp = self.oldest(rows.stamp)
        return [
            FollowerBearings(f, nb, rows.beta[self.rows_of(k)], rows.t, float(stamp[k]))
            for k, (f, nb) in enumerate(zip(self.followers, self.neighbours, strict=True))
        ]

    def oldest(self, stamp: NDArray[np.float64]) -> NDArray[np.float64]:
        """Each follower's oldest row stamp ``(F,)`` from the row stamps ``(E,)`` (+inf: no
        rows)."""
        if not self.n_rows:
            return np.full(len(self.followers), math.inf)
        return np.asarray(np.minimum.reduceat(stamp, self.starts))


@dataclass(frozen=True, slots=True)
class BearingRows:
    """One tick's measured bearings in a :class:`FollowerLayout`'s row order.

    ``beta`` ``(E, d)`` β_ij (mission frame, unit vectors; NaN where a bearing is
    undefined), ``stamp`` ``(E,)`` coordinator-clock time of the positions each was
    measured from, ``t`` the mission time (s since forming began) for R(t)/Q(t), ``now``
    the coordinator-clock time they were handed over.
    """

    beta: NDArray[np.float64]
    stamp: NDArray[np.float64]
    t: float
    now: float


@dataclass(frozen=True, slots=True)
class CommandRows:
    """The latest command of each follower of a layout.

    ``u`` ``(F, d)`` m/s (mission axes), ``stamp`` ``(F,)`` the coordinator-clock stamp of
    the oldest bearing each was computed from (``-inf``: no command yet), so a command
    computed from old bearings looks old to the tick loop.
    """

    u: NDArray[np.float64]
    stamp: NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class FollowerBearings:
    """The bearings of one follower's own edges: what its controller may see.

    ``neighbours`` ``(E_i,)`` agent ids j ∈ N_i; ``beta`` ``(E_i, d)`` measured β_ij;
    ``t`` the mission time; ``stamp`` the coordinator-clock time of the oldest position used.
    """

    follower: int
    neighbours: tuple[int, ...]
    beta: NDArray[np.float64]
    t: float
    stamp: float


@dataclass(frozen=True, slots=True)
class Command:
    """A follower's velocity command ``(d,)`` m/s (mission axes), from bearings stamped
    ``stamp``."""

    follower: int
    velocity: NDArray[np.float64]
    stamp: float


class BoundMemo:
    """R(t)/Q(t) of a law, evaluated once per time value (the controllers of one process
    share it)."""

    __slots__ = ("_t", "_value", "law")

    def __init__(self, law: Law) -> None:
        self.law = law
        self._t = math.nan
        self._value = 0.0

    def __call__(self, t: float) -> float:
        if t != self._t:
            self._value = self.law.bound_at(t)
            self._t = t
        return self._value


class FollowerController:
    """One follower's controller: its own β*_ij, its law and parameters, nothing else.

    ``command(bearings)`` returns u_i ``(d,)`` for that follower's measured bearings at
    mission time ``bearings.t``. It never sees a position.
    """

    __slots__ = ("_bound", "_sum", "beta_star", "follower", "law", "neighbours")

    def __init__(
        self,
        follower: int,
        neighbours: Sequence[int],
        beta_star: NDArray[np.float64],
        law: Law,
        bound: BoundMemo | None = None,
    ) -> None:
        self.follower = int(follower)
        self.neighbours = tuple(int(j) for j in neighbours)
        self.beta_star = np.array(beta_star, dtype=float)
        self.beta_star.setflags(write=False)
        self.law = law
        self._sum = EdgeSum(np.zeros(len(self.neighbours), dtype=np.intp), 1)
        self._bound = bound if bound is not None else BoundMemo(law)

    def command(self, bearings: FollowerBearings) -> Command:
        if bearings.follower != self.follower or bearings.neighbours != self.neighbours:
            raise ValueError(
                f"controller of agent {self.follower} was handed the bearings of "
                f"agent {bearings.follower} / neighbours {bearings.neighbours}"
            )
        # (9)/(37)/(51)/baseline summed over this follower's own edges only.
        u = self.law.commands(bearings.beta, self.beta_star, self._sum, 1, self._bound(bearings.t))[
            0
        ]
        return Command(self.follower, u, bearings.stamp)


def make_controllers(
    mission: Mission, law: Law | None = None, followers: Collection[int] | None = None
) -> list[FollowerController]:
    """One :class:`FollowerController` per follower (or per one of ``followers``), β*_ij from p*."""
    geo = mission.geometry()
    law = law or make_law(mission.protocol)
    pairs, _ = formation.follower_edges(geo.edges, geo.n_leaders)
    beta_star = formation.bearings(geo.p_star, pairs)
    bound = BoundMemo(law)
    out = []
    for k in range(geo.n_leaders, geo.n):
        if followers is not None and int(geo.ids[k]) not in followers:
            continue
        rows = np.flatnonzero(pairs[:, 0] == k)
        out.append(
            FollowerController(
                int(geo.ids[k]),
                [int(geo.ids[j]) for j in pairs[rows, 1]],
                beta_star[rows],
                law,
                bound,
            )
        )
    return out


class BatchedControllers:
    """Several followers' controllers evaluated in one vectorised call.

    Each follower's law is a sum over its own edges only, so stacking the followers'
    rows ``(E, d)`` with their owner index and evaluating the law once gives, row for
    row, what each :class:`FollowerController` computes alone (the tests check it):
    the controllers still see nothing but their own β_ij and β*_ij.
    """

    def __init__(self, controllers: Sequence[FollowerController]) -> None:
        if not controllers:
            raise ValueError("a batch needs at least one controller")
        self.controllers = list(controllers)
        self.layout = FollowerLayout(
            tuple(c.follower for c in self.controllers),
            tuple(c.neighbours for c in self.controllers),
        )
        self.beta_star = np.concatenate([c.beta_star for c in self.controllers])
        self.beta_star.setflags(write=False)
        self.law = self.controllers[0].law
        if any(c.law != self.law for c in self.controllers):
            raise ValueError("a batch evaluates one law; these controllers fly several")
        self._sum = EdgeSum(self.layout.owner, len(self.controllers))
        self._bound = BoundMemo(self.law)

    def rows(self, beta: NDArray[np.float64], t: float) -> NDArray[np.float64]:
        """u ``(F, d)`` for the stacked rows ``beta`` ``(E, d)`` of :attr:`layout` at mission
        time ``t``."""
        return self.law.commands(
            beta, self.beta_star, self._sum, len(self.controllers), self._bound(t)
        )

    def subset(
        self, beta: NDArray[np.float64], followers: Sequence[int], t: float
    ) -> NDArray[np.float64]:
        """u ``(len(followers), d)`` for some of the followers (indices into :attr:`layout`),
        ``beta`` their rows stacked in that order."""
        rows = (
            np.concatenate(
                [
                    np.arange(self.layout.rows_of(k).start, self.layout.rows_of(k).stop)
                    for k in followers
                ]
            )
            if len(followers)
            else np.zeros(0, np.intp)
        )
        degree = [len(self.layout.neighbours[k]) for k in followers]
        owner = np.repeat(np.arange(len(followers), dtype=np.intp), degree)
        return self.law.commands(beta, self.beta_star[rows], owner, len(followers), self._bound(t))
