"""Seeded, replayable impairments of sensing, actuation and robots (``FormationEnv(impairments=)``).

:class:`Impairments` is the validated description (a dict or TOML table maps onto it, every bad
field named); :class:`ImpairmentState` is one episode's faults, drawn at reset from a generator
the env derives from its own seeded RNG, so a seed replays the same faults. With every field
at its default nothing is drawn and the env is today's exactly. The LIDAR's own range noise
and ray dropout stay in ``lidar={...}``; dead rings and spurious returns are here.
Pure numpy: the functions below test without a simulator.
"""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from bulletform.occupancy import occupancy_maps


@dataclass(frozen=True)
class RobotEvent:
    """Something happens to robot ``robot`` at ``at_s`` seconds (a stop, a removal, a join)."""

    robot: int
    at_s: float


RobotStop = RobotEvent  # the name of the first kind of event


@dataclass(frozen=True)
class Impairments:
    """What goes wrong, and how much. Defaults: nothing."""

    lidar_noise_std_m: float | None = None
    """LIDAR range noise σ, m, in place of ``lidar={"noise_std_m": ...}`` (None = the LIDAR's own)"""
    ray_dropout: float | None = None
    """probability that a ray returns nothing, in place of ``lidar={"dropout": ...}`` (None = the
    LIDAR's own); both draw from the LIDAR's stream, as they always have"""
    dead_rings: tuple[int, ...] = ()
    """LIDAR rings (0 = lowest elevation … 15) that return nothing, on every robot"""
    spurious_rate: float = 0.0
    """probability that a ray returns a false hit at a uniform range along it (per ray, per scan)"""
    map_latency_steps: int = 0
    """the map a robot acts on is this many control steps old (the first map repeats at start)"""
    wheel_noise_std_mps: float = 0.0
    """Gaussian noise added to every commanded wheel speed, each step, m/s"""
    wheel_bias_std_mps: float = 0.0
    """a constant offset per robot and wheel, drawn at reset, Gaussian with this spread, m/s"""
    stops: tuple[RobotEvent, ...] = field(default=())
    """robots whose motors die, and when (``[{robot = 2, at_s = 30.0}]`` in TOML): each stays
    where it stops, an obstacle and a member of the team (its edges still count in E_g/d*)"""
    removals: tuple[RobotEvent, ...] = field(default=())
    """robots taken out of the team at a time (triangulation): gone from the world, the Gabriel
    graph and E_g/d*, which is then taken over the robots present"""
    joins: tuple[RobotEvent, ...] = field(default=())
    """robots absent from the start that join at a time (triangulation), placed at rest d*
    beyond the team's farthest robot from its centroid, in a direction drawn at random"""
    packet_loss: float = 0.0
    """share of the GNN's neighbour messages lost (each directed Gabriel link, each step)"""
    packet_loss_burst_steps: float = 0.0
    """0 = losses independent; >= 1 = bursty: a two-state Gilbert–Elliott channel per link (bad
    state loses every message, good none) whose bad spells last this many steps on average and
    whose long-run loss is ``packet_loss``"""
    message_latency_steps: int = 0
    """a message sent at step t arrives at step t + this"""
    message_max_age_steps: int = 20
    """a receiver drops what it holds from a neighbour once it is older than this (steps); it
    acts on the latest message of each neighbour younger than that, or without that neighbour"""

    @classmethod
    def from_any(cls, value, num_robots: int | None = None, duration_s: float | None = None):
        """None, an :class:`Impairments` or a dict of its fields → checked :class:`Impairments`;
        ``num_robots`` and ``duration_s`` (when known) bound robot indices and stop times."""
        if value is None:
            out = cls()
        elif isinstance(value, cls):
            out = value
        elif isinstance(value, dict):
            names = {f.name for f in fields(cls)}
            unknown = sorted(set(value) - names)
            if unknown:
                raise ValueError(f"unknown impairment(s): {unknown}; known: {sorted(names)}")
            kw = dict(value)
            if "dead_rings" in kw:
                kw["dead_rings"] = _int_tuple("dead_rings", kw["dead_rings"])
            for name in ("stops", "removals", "joins"):
                if name in kw:
                    kw[name] = tuple(_event(name, k, s) for k, s in enumerate(kw[name]))
            out = cls(**kw)
        else:
            raise TypeError(
                f"impairments must be a dict or Impairments, got {type(value).__name__}"
            )
        out.check(num_robots, duration_s)
        return out

    def check(self, num_robots: int | None = None, duration_s: float | None = None) -> None:
        """Raise ``ValueError`` naming the first field whose value is impossible."""
        self._check_values()
        self._check_events(num_robots, duration_s)

    def _check_values(self) -> None:
        """The sensing, actuation and link fields' ranges."""
        sigma = self.lidar_noise_std_m
        if sigma is not None and not (
            isinstance(sigma, (int, float)) and not isinstance(sigma, bool) and sigma >= 0
        ):
            raise ValueError(f"impairments.lidar_noise_std_m must be a number >= 0, got {sigma!r}")
        q = self.ray_dropout
        if q is not None and not (
            isinstance(q, (int, float)) and not isinstance(q, bool) and 0 <= q < 1
        ):
            raise ValueError(f"impairments.ray_dropout must lie in [0, 1), got {q!r}")
        nonneg = ("wheel_noise_std_mps", "wheel_bias_std_mps")
        for name in nonneg:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0):
                raise ValueError(f"impairments.{name} must be a number >= 0, got {v!r}")
        p = self.spurious_rate
        if not (isinstance(p, (int, float)) and not isinstance(p, bool) and 0 <= p <= 1):
            raise ValueError(f"impairments.spurious_rate must lie in [0, 1], got {p!r}")
        for name in ("map_latency_steps", "message_latency_steps", "message_max_age_steps"):
            k = getattr(self, name)
            if not (isinstance(k, int) and not isinstance(k, bool) and k >= 0):
                raise ValueError(f"impairments.{name} must be an integer >= 0, got {k!r}")
        p = self.packet_loss
        if not (isinstance(p, (int, float)) and not isinstance(p, bool) and 0 <= p < 1):
            raise ValueError(f"impairments.packet_loss must lie in [0, 1), got {p!r}")
        b = self.packet_loss_burst_steps
        if not (isinstance(b, (int, float)) and not isinstance(b, bool) and (b == 0 or b >= 1)):
            raise ValueError(f"impairments.packet_loss_burst_steps must be 0 or >= 1, got {b!r}")
        if b and p / (1 - p) / b > 1:
            raise ValueError(
                f"impairments.packet_loss_burst_steps: bursts of {b} steps cannot make a loss "
                f"of {p} (the good state would last under one step); use longer bursts"
            )
        if self.message_latency_steps > self.message_max_age_steps:
            raise ValueError(
                "impairments.message_latency_steps must not exceed message_max_age_steps "
                f"({self.message_latency_steps} > {self.message_max_age_steps}): every message "
                "would be too old on arrival"
            )
        if any(not 0 <= r < 16 for r in self.dead_rings):
            raise ValueError(f"impairments.dead_rings must lie in 0..15, got {self.dead_rings}")

    def _check_events(self, num_robots: int | None, duration_s: float | None) -> None:
        """Stops, removals and joins: robots in range, times in the episode, each robot once,
        at least two robots left."""
        named = []
        for name in ("stops", "removals", "joins"):
            for s in getattr(self, name):
                named.append(s.robot)
                if num_robots is not None and not 0 <= s.robot < num_robots:
                    raise ValueError(
                        f"impairments.{name}: robot {s.robot} out of range for {num_robots} robots"
                    )
                if s.at_s < 0 or (duration_s is not None and s.at_s > duration_s):
                    raise ValueError(
                        f"impairments.{name}: robot {s.robot} at {s.at_s} s, outside the "
                        f"episode [0, {duration_s}] s"
                    )
        if len(named) != len(set(named)):
            raise ValueError(
                "impairments: a robot may appear once in stops, removals and joins together"
            )
        gone = len(self.removals) + len(self.joins)
        if num_robots is not None and gone and num_robots - gone < 2:
            raise ValueError(
                f"impairments.removals/joins: {gone} of {num_robots} robots absent at some time "
                "would leave fewer than 2"
            )

    @property
    def active(self) -> bool:
        return self != Impairments()

    @property
    def communication(self) -> bool:
        """Whether the GNN's messages are impaired (the env then reports ``message_age``)."""
        return self.packet_loss > 0 or self.message_latency_steps > 0

    def changed(self) -> dict:
        """The fields that differ from the defaults, as in :meth:`to_dict`."""
        default = Impairments().to_dict()
        return {k: v for k, v in self.to_dict().items() if v != default[k]}

    def to_dict(self) -> dict:
        d = asdict(self)
        d["dead_rings"] = list(self.dead_rings)
        for name in ("stops", "removals", "joins"):
            d[name] = [asdict(s) for s in getattr(self, name)]
        return d


def _int_tuple(name: str, value) -> tuple[int, ...]:
    if not isinstance(value, (list, tuple)) or any(
        not isinstance(v, int) or isinstance(v, bool) for v in value
    ):
        raise ValueError(f"impairments.{name} must be a list of integers, got {value!r}")
    return tuple(value)


def _event(name: str, k: int, s) -> RobotEvent:
    if isinstance(s, RobotEvent):
        return s
    if not isinstance(s, dict) or set(s) != {"robot", "at_s"}:
        raise ValueError(f"impairments.{name}[{k}] must be {{robot = i, at_s = t}}, got {s!r}")
    robot, at_s = s["robot"], s["at_s"]
    if not isinstance(robot, int) or isinstance(robot, bool):
        raise ValueError(f"impairments.{name}[{k}].robot must be an integer, got {robot!r}")
    if not isinstance(at_s, (int, float)) or isinstance(at_s, bool):
        raise ValueError(f"impairments.{name}[{k}].at_s must be a number, got {at_s!r}")
    return RobotEvent(robot, float(at_s))


class ImpairmentState:
    """One episode's faults: the wheel biases drawn at reset, the noise stream, the map delay line."""

    def __init__(self, imp: Impairments, rng: np.random.Generator, num_robots: int):
        self.imp = imp
        self.rng = rng
        self.bias_mps = (
            rng.normal(0.0, imp.wheel_bias_std_mps, (num_robots, 2))
            if imp.wheel_bias_std_mps > 0
            else np.zeros((num_robots, 2))
        )
        self._maps: deque = deque(maxlen=imp.map_latency_steps + 1)

    def wheels(self, wheel_mps: np.ndarray, time_s: float) -> np.ndarray:
        """The wheel speeds the motors realise, m/s ``(N, 2)``, for commands ``wheel_mps`` at
        ``time_s`` (the time the step starts): bias and noise added, stopped robots at 0."""
        return actuate(wheel_mps, self.bias_mps, self.imp, self.rng, time_s)

    def delayed(self, maps: np.ndarray) -> np.ndarray:
        """The maps the robots act on now, given this step's fresh ``maps``."""
        if not self._maps:  # at reset: the first map stands for the ones before it
            self._maps.extend([maps] * (self.imp.map_latency_steps + 1))
        else:
            self._maps.append(maps)
        return self._maps[0].copy()  # a new array each step, as Gymnasium expects


def present(imp: Impairments, num_robots: int, time_s: float) -> np.ndarray:
    """``bool (N,)``: robots in the team at ``time_s`` (not yet removed, already joined)."""
    out = np.ones(num_robots, bool)
    for s in imp.removals:
        if time_s >= s.at_s - 1e-9:
            out[s.robot] = False
    for s in imp.joins:
        if time_s < s.at_s - 1e-9:
            out[s.robot] = False
    return out


def join_position(
    positions: np.ndarray, present_mask: np.ndarray, d_star: float, rng: np.random.Generator
) -> tuple[np.ndarray, float]:
    """Where a joining robot appears: d* beyond the present robot farthest from their centroid,
    in a uniform direction from it, with a uniform heading. Every present robot is then at
    least d* away."""
    p = positions[present_mask]
    centre = p.mean(0)
    reach = np.linalg.norm(p - centre, axis=1).max() + d_star
    angle, heading = rng.uniform(0, 2 * np.pi, 2)
    return centre + reach * np.array([np.cos(angle), np.sin(angle)]), float(heading)


def event_times(imp: Impairments) -> list[float]:
    """The times of every robot event (stops, removals, joins), sorted."""
    return sorted(s.at_s for s in (*imp.stops, *imp.removals, *imp.joins))


def stopped(imp: Impairments, num_robots: int, time_s: float) -> np.ndarray:
    """``bool (N,)``: robots whose motors are dead at ``time_s``."""
    out = np.zeros(num_robots, bool)
    for s in imp.stops:
        if time_s >= s.at_s - 1e-9:
            out[s.robot] = True
    return out


def actuate(
    wheel_mps: np.ndarray,
    bias_mps: np.ndarray,
    imp: Impairments,
    rng: np.random.Generator,
    time_s: float,
) -> np.ndarray:
    """Commanded ``(N, 2)`` wheel speeds + per-robot bias + fresh Gaussian noise (drawn only when
    its σ > 0); robots stopped by ``time_s`` get 0. m/s throughout."""
    out = np.asarray(wheel_mps, dtype=float) + bias_mps
    if imp.wheel_noise_std_mps > 0:
        out = out + rng.normal(0.0, imp.wheel_noise_std_mps, out.shape)
    out[stopped(imp, len(out), time_s)] = 0.0
    return out


def spurious_maps(
    rng: np.random.Generator,
    num_robots: int,
    rate: float,
    directions: np.ndarray,
    start_m: np.ndarray,
    end_m: np.ndarray,
    height_m: float,
    ground_filter_m: float,
) -> np.ndarray:
    """``uint8 (N, 100, 100)`` cells marked by false returns: each of the ``R`` rays
    (body-frame unit ``directions (R, 3)``, cast from ``start_m`` to ``end_m`` along them) of
    each robot returns, with probability ``rate``, a hit at a uniform range along it; hits
    below ``ground_filter_m`` are removed as the real ones are."""
    hits = rng.random((num_robots, len(directions))) < rate
    owner, ray = np.nonzero(hits)
    r = start_m[ray] + rng.random(len(ray)) * (end_m[ray] - start_m[ray])
    pts = directions[ray] * r[:, None]
    keep = pts[:, 2] + height_m >= ground_filter_m
    return occupancy_maps(pts[keep, :2], owner[keep], num_robots)


class Channel:
    """The Gabriel-graph message links of one episode, content-free: which step's message each
    robot holds from each other robot. At step t every robot sends to its Gabriel neighbours of
    step t; each directed link loses the message (independently, or when its Gilbert–Elliott
    state is bad), else it arrives at t + latency; a receiver keeps the newest message it got
    from each sender and drops it once older than ``message_max_age_steps``."""

    def __init__(self, imp: Impairments, rng: np.random.Generator, num_robots: int):
        self.imp, self.rng, self.n = imp, rng, num_robots
        self.held = np.full((num_robots, num_robots), -1, np.int64)  # [receiver, sender] sent step
        self.bad = np.zeros((num_robots, num_robots), bool)  # Gilbert–Elliott state per link
        self.pending: deque = deque()  # (arrival step, sent-step matrix, -1 = nothing)
        b, p = imp.packet_loss_burst_steps, imp.packet_loss
        self.p_bad_to_good = 1.0 / b if b else 0.0
        self.p_good_to_bad = p / (1 - p) / b if b else 0.0

    def lost(self) -> np.ndarray:
        """``bool (N, N)``: which links lose this step's message (draws one step of the channel)."""
        imp, shape = self.imp, (self.n, self.n)
        if imp.packet_loss == 0:
            return np.zeros(shape, bool)
        if not imp.packet_loss_burst_steps:
            return self.rng.random(shape) < imp.packet_loss
        u = self.rng.random(shape)
        self.bad = np.where(self.bad, u >= self.p_bad_to_good, u < self.p_good_to_bad)
        return self.bad.copy()

    def step(self, step: int, edges: np.ndarray) -> np.ndarray:
        """Send step ``step``'s messages over the Gabriel ``edges (E, 2)`` and deliver what arrives
        now; returns ``message_age int (N, N)``: [i, j] = how many steps old robot i's message
        from robot j is (0 = sent now), -1 = none held."""
        link = np.zeros((self.n, self.n), bool)
        if len(edges):
            link[edges[:, 0], edges[:, 1]] = link[edges[:, 1], edges[:, 0]] = True
        sent = np.where(link & ~self.lost(), step, -1)
        self.pending.append((step + self.imp.message_latency_steps, sent))
        while self.pending and self.pending[0][0] <= step:
            self.held = np.maximum(self.held, self.pending.popleft()[1])
        age = step - self.held
        return np.where((self.held >= 0) & (age <= self.imp.message_max_age_steps), age, -1)
