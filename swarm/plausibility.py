"""Plausibility bounds on a peer's state, from the mission, and the bound on how much a
neighbour's weight and delta can move one robot's step (docs/protocol.md, "Plausibility bounds").

A state that decodes (``swarm.wire``: types, finite floats, ranges) can still be one that no
member of the fleet could publish: a radius of 1e4 m, a point far outside the workspace, a weight
of 1e6 m^2, a delta of 1e300 m^2, a stranger's id. ``state_rejection`` names the bound a state
breaks (a stable reason, which the receiver counts), against ``PeerBounds``: numbers derived from
the mission once, at construction (workspace S, the robots' ids and radii, the agents'
parameters). ``ExchangeLimiter`` then bounds what a plausible neighbour's weight and delta do
to this robot's cell (eq. 1) and weight law (eq. 31) in one period.

The derivations (units m, m^2, s):

- ``r_max``: the largest uncertainty radius of the fleet: the scenario robots' largest, or a
  configured bound if larger (on hardware the bridge's radius grows with the distance driven).
- ``tolerance`` = min(r_max, D) + rho, rho = l + r_robot, D the diameter of S: a point P lies l
  ahead of the axle centre, the body reaches r_robot past it, and the measured point is within
  r_i of the true one. A radius beyond D says nothing more (the robot is in S anyway).
- ``reach`` = D + 2 tolerance: the farthest apart two plausible points can be. In a workspace
  with obstacles D is the geodesic one (``swarm.rooms.geodesic_diameter``), which the cells'
  distances and costs use.
- ``target_reach`` (obstacles only, else 0): a geodesic cell's target T = P + G (``swarm.rooms``)
  lies within |G| <= D_geodesic of P, so up to that beyond ``tolerance`` outside S.
- ``gain_max`` = 1 / theta_floor: no estimator outputs more per axis (``gain_from_theta``), so
  f(K_hat) = |K_hat| <= sqrt(2) gain_max =: F.
- ``weight_span`` = reach^2 + F: weights enter the cells only through differences, and a
  difference larger than reach^2 empties one of the two cells (|q - P_i|^2 - |q - P_j|^2 <=
  reach^2 for every q of S), so it carries no more geometric information; the law drives the
  differences to f(K_i) - f(K_j) (Corollary 1), at most F. A weight further than that from the
  receiver's own is no member's.
- ``delta_span`` = weight_span + F, since delta = w - f(K_hat) (eq. 30) with 0 <= f <= F.
- ``exchange`` = f(K_hat(0)), K_hat(0) the estimators' start (4.71 with the paper's theta0 =
  0.3 s): every delta starts at w0 - f(K_hat(0)) and the estimates move from K_hat(0) toward the
  true gains, so the deltas disagree by the estimates' disagreement, within [0, f(K_hat(0))],
  and the weights converge to differences f(K_i) - f(K_j) (Corollary 1), within the same. In
  every bundled scenario (HNN and base estimators, both laws) the largest difference between
  two robots' deltas was 3.4 m^2, of weights 3.8 m^2. A larger honest difference is not an
  error: the clamp is odd in the difference, so it only slows the exchange (the sum and the
  equilibrium stay).
- ``exchange_step`` = exchange (1 + min(1, dt g (n - 1))): how far an honest delta can move in
  one control period dt: the estimator's jump, at most f(K_hat(0)), plus the law's own change of
  the weight, at most dt g |N_i| exchange with g = k_w (eq. 31) or k_w / mass_floor ([22]),
  which the exact step of a stall caps at exchange (``swarm.weights``); n - 1 neighbours at most
  (5.37 m^2 for paper-15 at 20 Hz; an honest delta moved by at most 3.95 m^2 in a step).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

from . import wire
from .ratelog import RejectionLog
from .wire import MAX_NEIGHBOURS, State

#: Relative slack on the diagnostics' bounds (quadrature of the cell moments), and on eq. 30.
_SLACK = 1e-3
_EQ30_SLACK = 1e-9


@dataclass(frozen=True)
class PeerBounds:
    """What a member's state can say (see the module docstring for each derivation).

    edges: the workspace's half-planes (n_x, n_y, offset), outward unit normals; tolerance (m):
    how far outside S a point may lie; r_max (m); reach (m); gain_max (1/s per axis);
    weight_span, delta_span (m^2): around the reference weight and delta; area_max (m^2) and
    mass_max: of S; exchange, exchange_step (m^2): the bounds of ``ExchangeLimiter`` (around
    this robot's own values, and per control period); roster: the fleet's ids (None: unknown);
    initial_weight (m^2): w0, the reference without a receiver's own state; eq30: whether
    delta must equal w - |K_hat| (every agent publishes exactly that; a monitor that only draws
    the values may do without).
    """

    edges: tuple[tuple[float, float, float], ...]
    tolerance: float
    r_max: float
    reach: float
    gain_max: float
    weight_span: float
    delta_span: float
    area_max: float
    mass_max: float
    exchange: float
    exchange_step: float
    roster: frozenset[int] | None = None
    initial_weight: float = 0.0
    eq30: bool = True
    #: How much farther outside S than ``tolerance`` a target may lie (m; a room's T = P + G).
    target_reach: float = 0.0
    max_list: int = field(init=False)

    def __post_init__(self) -> None:
        n = MAX_NEIGHBOURS if self.roster is None else max(len(self.roster) - 1, 0)
        object.__setattr__(self, "max_list", n)

    def outside(self, point: tuple[float, float]) -> float:
        """How far (m) ``point`` lies outside S along the worst edge (<= 0 inside)."""
        x, y = point
        return max(nx * x + ny * y - c for nx, ny, c in self.edges)

    @classmethod
    def for_agent(cls, agent, *, ids: Iterable[int] | None = None,
                  radii: Iterable[float] | None = None, r_max: float | None = None,
                  initial_weight: float = 0.0, eq30: bool = True) -> PeerBounds:
        """The bounds for ``agent`` (a ``swarm.agent.Agent``: workspace, density, parameters,
        estimator): ``ids`` the roster and ``radii`` the robots' uncertainty radii (m) where
        known; ``r_max`` (m) a configured bound on the radius (the larger of it and the radii
        wins; neither given: no bound); ``initial_weight`` w0 (m^2); ``eq30``: see the class."""
        from .geometry import workspace_mass

        ws = agent.ws
        largest = max((float(r) for r in radii), default=0.0) if radii is not None else None
        if r_max is None:
            bound = math.inf if largest is None else largest
        else:
            bound = max(float(r_max), largest or 0.0)
        diameter = float(ws.diameter)
        tolerance = min(bound, diameter) + float(agent.params.control.rho)
        reach = diameter + 2.0 * tolerance
        target_reach = 0.0
        if ws.has_obstacles:
            from .rooms import geodesic_diameter

            target_reach = geodesic_diameter(ws)
            reach = target_reach + 2.0 * tolerance
        gain_max = _gain_max(agent.estimator)
        perf_max = math.hypot(gain_max, gain_max)
        k0 = agent.estimator.gain(agent.estimator.initial_state())
        area = float(ws.area)
        mass = area if agent.density is None else float(workspace_mass(ws, agent.density))
        edges = tuple((float(n[0]), float(n[1]), float(c)) for n, c in zip(ws.normals, ws.offsets))
        roster = None if ids is None else frozenset(int(i) for i in ids)
        exchange = math.hypot(float(k0[0]), float(k0[1]))
        wp = agent.params.weights
        gain = wp.k_w if wp.law == "paper" else wp.k_w / wp.mass_floor
        peers = MAX_NEIGHBOURS if roster is None else max(len(roster) - 1, 0)
        step = exchange * (1.0 + min(1.0, agent.params.period_s * gain * peers))
        return cls(edges=edges, tolerance=tolerance, r_max=bound, reach=reach, gain_max=gain_max,
                   weight_span=reach * reach + perf_max,
                   delta_span=reach * reach + 2.0 * perf_max, area_max=area, mass_max=mass,
                   exchange=exchange, exchange_step=step, roster=roster,
                   initial_weight=float(initial_weight), eq30=eq30, target_reach=target_reach)

    @classmethod
    def for_scenario(cls, sc, agent, *, r_max: float | None = None,
                     initial_weight: float = 0.0, eq30: bool = True) -> PeerBounds:
        """The bounds of scenario ``sc``'s fleet for ``agent`` (built from ``sc``): its robots'
        ids are the roster, their radii give r_max (or the configured ``r_max`` if larger)."""
        return cls.for_agent(agent, ids=sc.ids().tolist(), radii=sc.radii().tolist(),
                             r_max=r_max, initial_weight=initial_weight, eq30=eq30)


def _gain_max(estimator) -> float:
    """The largest |K_hat| per axis (1/s) the estimator can output: 1 / its theta floor."""
    params = getattr(estimator, "params", None)
    floor = getattr(params, "theta_floor", None) or getattr(params, "theta_min", None)
    return math.inf if not floor else 1.0 / float(floor)


def state_rejection(state: State, bounds: PeerBounds, weight_ref: float | None = None,
                    delta_ref: float | None = None) -> str | None:
    """The reason ``state`` breaks a bound, or None if it is plausible.

    ``weight_ref`` and ``delta_ref`` (m^2): the receiver's own weight and delta, around which a
    peer's must lie (weights matter only through differences); without them, w0. Reasons:
    ``unknown_id``, ``radius``, ``outside_workspace``, ``gain_bound``, ``delta_mismatch`` (eq.
    30 does not hold), ``weight_bound``, ``delta_bound``, ``diagnostics`` (target, area, mass or
    cost impossible in S), ``neighbour_list``. (``delta_mismatch`` only with ``bounds.eq30``.)
    """
    before, after = static_rejections(state, bounds)
    return before or exchange_rejection(state, bounds, weight_ref, delta_ref) or after


def static_rejections(state: State, bounds: PeerBounds) -> tuple[str | None, str | None]:
    """The bounds of ``state_rejection`` that do not depend on the receiver's own weight and
    delta: (the first broken among those checked before the weight and delta bounds, the first
    among those after), each None if none is. The same for every receiver with the same
    ``bounds``, so the agents of one process can share it (``StaticMemo``)."""
    b = bounds
    me = state.header.id
    if b.roster is not None and me not in b.roster:
        return "unknown_id", None
    if state.radius > b.r_max:
        return "radius", None
    if b.outside(state.point) > b.tolerance:
        return "outside_workspace", None
    kx, ky = state.k_hat
    if abs(kx) > b.gain_max or abs(ky) > b.gain_max:
        return "gain_bound", None
    w, perf = state.weight, math.hypot(kx, ky)
    if b.eq30 and abs(state.delta - (w - perf)) > _EQ30_SLACK * (1.0 + abs(w) + perf):
        return "delta_mismatch", None
    if not _diagnostics_plausible(state, b):
        return None, "diagnostics"
    nbs = state.neighbours
    if len(nbs) > b.max_list or me in nbs or len(set(nbs)) != len(nbs) or \
            (b.roster is not None and not b.roster.issuperset(nbs)):
        return None, "neighbour_list"
    return None, None


def exchange_rejection(state: State, bounds: PeerBounds, weight_ref: float | None = None,
                       delta_ref: float | None = None) -> str | None:
    """``weight_bound`` or ``delta_bound`` when ``state``'s weight or delta (m^2) lies further
    than the spans from the receiver's own (``weight_ref``, ``delta_ref``; None: w0), else
    None. Per receiver: it is what one agent's own values make of a peer's."""
    b = bounds
    w0 = b.initial_weight
    if abs(state.weight - (w0 if weight_ref is None else weight_ref)) > b.weight_span:
        return "weight_bound"
    if abs(state.delta - (w0 if delta_ref is None else delta_ref)) > b.delta_span:
        return "delta_bound"
    return None


#: Entries a ``StaticMemo`` keeps (the oldest go first beyond it).
STATIC_MEMO = 8192


class StaticMemo:
    """``static_rejections`` of each (state, bounds), computed once per process: the agents of
    one host (``swarm.host``) screen the very same decoded ``State`` objects (``wire``'s decode
    memo hands every receiver of a payload one object), most of them against equal bounds.

    Keyed by the identity of the state and of the bounds, each entry holding both (so neither
    id can be reused while the entry lives), at most ``size`` entries. What depends on the
    receiver (its own weight and delta, its clock) is never in it.
    """

    def __init__(self, size: int = STATIC_MEMO) -> None:
        self.size = int(size)
        self._entries: dict[tuple[int, int], tuple[State, PeerBounds,
                                                   tuple[str | None, str | None]]] = {}
        self.hits = 0
        self.misses = 0
        self._bounds: dict[PeerBounds, PeerBounds] = {}

    def canonical(self, bounds: PeerBounds) -> PeerBounds:
        """The first ``PeerBounds`` equal to ``bounds`` this memo was given (``bounds`` itself
        the first time): agents whose bounds are equal then share their entries."""
        return self._bounds.setdefault(bounds, bounds)

    def get(self, state: State, bounds: PeerBounds) -> tuple[str | None, str | None]:
        """``static_rejections(state, bounds)``, from the memo when it holds it."""
        key = (id(state), id(bounds))
        entry = self._entries.get(key)
        if entry is not None and entry[0] is state and entry[1] is bounds:
            self.hits += 1
            return entry[2]
        self.misses += 1
        found = static_rejections(state, bounds)
        if len(self._entries) >= self.size:
            del self._entries[next(iter(self._entries))]
        self._entries[key] = (state, bounds, found)
        return found


def _diagnostics_plausible(state: State, b: PeerBounds) -> bool:
    """Target within the tolerance (plus ``target_reach``) of S, area and mass at most S's, and cost (the sender's term
    of eq. 7, second moment minus w times mass) within [-|w| M, M (reach^2 + |w|)]."""
    if b.outside(state.target) > b.tolerance + b.target_reach:
        return False
    if state.area > b.area_max * (1.0 + _SLACK) or state.mass > b.mass_max * (1.0 + _SLACK):
        return False
    scale = b.mass_max * (1.0 + _SLACK)
    return abs(state.cost) <= scale * (b.reach * b.reach + abs(state.weight)) + 1e-9


def _toward(held: float, value: float, step: float) -> float:
    """``value`` if within ``step`` of ``held``, else ``held`` moved by ``step`` toward it."""
    if abs(value - held) <= step:
        return value
    return held + math.copysign(step, value - held)


def _within(value: float, centre: float, bound: float) -> float:
    """``value`` if within ``bound`` of ``centre``, else the nearest end of that interval."""
    if abs(value - centre) <= bound:
        return value
    return centre + math.copysign(bound, value - centre)


@dataclass
class _Held:
    weight: float
    delta: float
    at: float


class ExchangeLimiter:
    """The weight and delta of each neighbour that enter this robot's step, bounded (m^2).

    Two bounds, both inactive for honest neighbours (their values pass through unchanged, bit
    for bit):

    - per period: the held value of a neighbour moves toward each newly accepted one by at most
      ``step`` per ``period_s`` elapsed since the last (``PeerBounds.exchange_step``: an honest
      delta moved by at most 3.95 m^2 in a step, the estimator's first);
    - around this robot's own: the value used lies within ``bound`` (``PeerBounds.exchange``)
      of this robot's own weight (or delta). In eq. 31 the term delta_i - delta_j is then
      clamped to [-bound, bound], an odd function of the pair's difference, so sum_i w_i stays
      conserved among honest robots (eq. 38), and one neighbour moves this robot's weight by at
      most k_w dt bound per period (paper law; k_w / M_i for [22]).
    """

    def __init__(self, bound: float, step: float, period_s: float) -> None:
        if not (bound > 0 and step > 0 and period_s > 0):
            raise ValueError(f"bound, step and period_s: must be > 0, got {bound!r}, "
                             f"{step!r}, {period_s!r}")
        self.bound = float(bound)
        self.step = float(step)
        self.period_s = float(period_s)
        self._held: dict[int, _Held] = {}
        self.rate_limited = 0  # accepted states whose weight or delta moved too far at once
        self.clamped = 0  # uses whose weight or delta was too far from this robot's own

    def update(self, robot: int, weight: float, delta: float, at: float) -> None:
        """A newly accepted state of neighbour ``robot`` arrived at ``at`` (s)."""
        h = self._held.get(robot)
        if h is None:
            self._held[robot] = _Held(weight, delta, at)
            return
        step = self.step * max(1.0, (at - h.at) / self.period_s)
        w, d = _toward(h.weight, weight, step), _toward(h.delta, delta, step)
        if w != weight or d != delta:
            self.rate_limited += 1
        h.weight, h.delta, h.at = w, d, at

    def bounded(self, robot: int, weight: float, delta: float, own_weight: float,
                own_delta: float) -> tuple[float, float]:
        """The (weight, delta) of neighbour ``robot`` to use in this step; ``weight``, ``delta``
        are its published ones (used when nothing is held)."""
        h = self._held.get(robot)
        if h is not None:
            weight, delta = h.weight, h.delta
        w, d = _within(weight, own_weight, self.bound), _within(delta, own_delta, self.bound)
        if w != weight or d != delta:
            self.clamped += 1
        return w, d

    def held(self) -> list[int]:
        """The neighbours with a held value."""
        return sorted(self._held)

    def forget(self, robot: int) -> None:
        """Drop what is held of ``robot`` (it left the peer table)."""
        self._held.pop(robot, None)


def screen_sample(key: str, payload: bytes, fleet: str, kind: str, wall_now_s: float,
                  robots: object, bounds: PeerBounds, errors: RejectionLog
                  ) -> tuple[wire.Message | None, str | None]:
    """A received sample as (message, None) when it decodes and, for a state, is plausible;
    else (None, the rejection reason). An exception other than a ``WireError`` is a bug, never
    the sender's doing: reason ``internal``, logged on ``errors``, never raised."""
    try:
        msg = wire.decode_sample(key, payload, fleet, kind, wall_now_s, robots)
        reason = state_rejection(msg, bounds) if isinstance(msg, State) else None
    except wire.WireError as exc:
        return None, exc.reason
    except Exception as exc:
        errors.reject("internal", f"on {key[:80]}: {type(exc).__name__}: {exc}")
        return None, "internal"
    return (msg, None) if reason is None else (None, reason)
