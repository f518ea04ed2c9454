"""Seeded fault injection for the SITL: the wire (each direction) and the plant.

Wire faults act on whole UDP datagrams (as a lossy radio or network would), per direction:
``uplink`` = client -> SITL, ``downlink`` = SITL -> client. Each datagram is independently

* lost with probability ``loss_pct`` / 100;
* delayed by ``latency_s`` + U(0, ``jitter_s``) of *simulated* time (so lockstep and real time
  see the same delays); datagrams overtake each other when their delays differ;
* with probability ``reorder_pct`` / 100 held back a further ``reorder_hold_s`` (it then arrives
  after datagrams sent later);
* with probability ``duplicate_pct`` / 100 delivered twice (the copy with its own delay).

Plant faults, each from a simulated time on (None = never):

* telemetry freeze: from ``freeze_at_s`` for ``freeze_for_s`` the offboard link sends no
  telemetry streams at all (HEARTBEAT still goes out: the autopilot is alive, its estimator
  output is not);
* gyro bias step: ``gyro_bias_step_rad_s`` (FLU) added to the measured rates from
  ``gyro_bias_at_s``;
* thrust loss: the produced thrust is multiplied by (1 - ``thrust_loss_fraction``) from
  ``thrust_loss_at_s`` (e.g. 0.2 = a 20 % loss of every motor's thrust);
* wind gust: a "1 - cos" discrete gust of peak ``gust_enu_m_s`` lasting ``gust_duration_s`` from
  ``gust_at_s``, acting as drag ``gust_drag_n_per_m_s`` (N per m/s) times the gust velocity.

Everything random comes from one `random.Random(seed)` per direction, so the same seed and the
same traffic give the same faults. Pure: time is passed in, no sockets, no clocks.
"""

from __future__ import annotations

import heapq
import math
import random
from dataclasses import dataclass, field, fields
from typing import Generic, TypeVar

from offboard.errors import ConfigError
from offboard.frames import Vec3


@dataclass(frozen=True, slots=True)
class LinkFaults:
    """Faults of one direction of the wire. Percentages 0..100, times in simulated seconds."""

    loss_pct: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    duplicate_pct: float = 0.0
    reorder_pct: float = 0.0
    reorder_hold_s: float = 0.03

    def __post_init__(self) -> None:
        for name in ("loss_pct", "duplicate_pct", "reorder_pct"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= 100.0):
                raise ConfigError(name, f"{v!r} is not a percentage", "give 0..100")
        for name in ("latency_s", "jitter_s", "reorder_hold_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= 10.0):
                raise ConfigError(name, f"{v!r} is not a delay in seconds", "give 0..10 s")

    @property
    def active(self) -> bool:
        return bool(
            self.loss_pct or self.latency_s or self.jitter_s or self.duplicate_pct or self.reorder_pct
        )


@dataclass(frozen=True, slots=True)
class FaultConfig:
    """All faults of one SITL run (the default injects nothing)."""

    seed: int = 0
    uplink: LinkFaults = field(default_factory=LinkFaults)
    downlink: LinkFaults = field(default_factory=LinkFaults)
    freeze_at_s: float | None = None
    freeze_for_s: float = math.inf
    gyro_bias_at_s: float | None = None
    gyro_bias_step_rad_s: Vec3 = (0.0, 0.0, 0.0)
    thrust_loss_at_s: float | None = None
    thrust_loss_fraction: float = 0.0
    gust_at_s: float | None = None
    gust_enu_m_s: Vec3 = (0.0, 0.0, 0.0)
    gust_duration_s: float = 2.0
    gust_drag_n_per_m_s: float = 0.25

    def __post_init__(self) -> None:
        for name in ("freeze_at_s", "gyro_bias_at_s", "thrust_loss_at_s", "gust_at_s"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(name, f"{v!r} is not a simulated time >= 0", "give seconds since boot")
        if not (self.freeze_for_s > 0):
            raise ConfigError(
                "freeze_for_s",
                f"{self.freeze_for_s!r} is not a positive duration",
                "give seconds (inf = until the end)",
            )
        if not (0.0 <= self.thrust_loss_fraction < 1.0):
            raise ConfigError(
                "thrust_loss_fraction",
                f"{self.thrust_loss_fraction!r} is not in [0, 1)",
                "e.g. 0.2 for a 20 % thrust loss",
            )
        for name in ("gyro_bias_step_rad_s", "gust_enu_m_s"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise ConfigError(name, f"{v!r} is not three finite numbers", "e.g. (0.05, 0, 0)")
        if not (self.gust_duration_s > 0 and math.isfinite(self.gust_duration_s)):
            raise ConfigError("gust_duration_s", f"{self.gust_duration_s!r} is not a positive duration")

    @property
    def wire_active(self) -> bool:
        return self.uplink.active or self.downlink.active

    # -- plant faults, pure functions of simulated time ------------------------------------
    def frozen(self, t_s: float) -> bool:
        return self.freeze_at_s is not None and self.freeze_at_s <= t_s < self.freeze_at_s + self.freeze_for_s

    def gyro_bias(self, t_s: float) -> Vec3 | None:
        if self.gyro_bias_at_s is not None and t_s >= self.gyro_bias_at_s:
            return self.gyro_bias_step_rad_s
        return None

    def thrust_scale(self, t_s: float) -> float:
        if self.thrust_loss_at_s is not None and t_s >= self.thrust_loss_at_s:
            return 1.0 - self.thrust_loss_fraction
        return 1.0

    def gust_force_enu_n(self, t_s: float) -> Vec3 | None:
        if self.gust_at_s is None:
            return None
        tau = t_s - self.gust_at_s
        if not (0.0 <= tau <= self.gust_duration_s):
            return None
        k = self.gust_drag_n_per_m_s * 0.5 * (1.0 - math.cos(2.0 * math.pi * tau / self.gust_duration_s))
        g = self.gust_enu_m_s
        return (k * g[0], k * g[1], k * g[2])


@dataclass(frozen=True, slots=True)
class FaultStats:
    sent: int
    lost: int
    duplicated: int
    reordered: int
    delivered: int


#: what a pipe carries: a datagram (downlink) or a datagram with its sender (uplink)
Item = TypeVar("Item")


class FaultyPipe(Generic[Item]):
    """One direction of the wire: `submit(data, t_s)` takes a datagram at simulated time t_s,
    `due(t_s)` returns those whose delivery time has come, in delivery order."""

    def __init__(self, faults: LinkFaults, seed: int) -> None:
        self.f = faults
        self._rng = random.Random(seed)
        self._heap: list[tuple[float, int, Item]] = []
        self._n = 0
        self.sent = self.lost = self.duplicated = self.reordered = self.delivered = 0

    def _delay(self) -> float:
        f = self.f
        d = f.latency_s + (self._rng.uniform(0.0, f.jitter_s) if f.jitter_s else 0.0)
        if f.reorder_pct and self._rng.random() * 100.0 < f.reorder_pct:
            self.reordered += 1
            d += f.reorder_hold_s
        return d

    def submit(self, data: Item, t_s: float) -> None:
        self.sent += 1
        f = self.f
        if f.loss_pct and self._rng.random() * 100.0 < f.loss_pct:
            self.lost += 1
            return
        copies = 1
        if f.duplicate_pct and self._rng.random() * 100.0 < f.duplicate_pct:
            self.duplicated += 1
            copies = 2
        for _ in range(copies):
            self._n += 1
            heapq.heappush(self._heap, (t_s + self._delay(), self._n, data))

    def due(self, t_s: float) -> list[Item]:
        out: list[Item] = []
        h = self._heap
        while h and h[0][0] <= t_s + 1e-9:
            out.append(heapq.heappop(h)[2])
        self.delivered += len(out)
        return out

    @property
    def pending(self) -> int:
        return len(self._heap)

    def stats(self) -> FaultStats:
        return FaultStats(self.sent, self.lost, self.duplicated, self.reordered, self.delivered)


# -- parsing (CLI flags and the `[faults]` table of a sim config) --------------------------

_LINK_KEYS = {f.name for f in fields(LinkFaults)}
_TOP_KEYS = {f.name for f in fields(FaultConfig)} - {"uplink", "downlink"}


def faults_from_mapping(table: dict, where: str = "[faults]") -> FaultConfig:
    """A `FaultConfig` from a TOML-like table: top-level keys of `FaultConfig`, plus ``both``,
    ``uplink`` and ``downlink`` sub-tables of `LinkFaults` keys (``both`` applies to each
    direction, a direction's own keys win). Unknown keys are rejected."""
    if not isinstance(table, dict):
        raise ConfigError(where, "must be a table")
    kw: dict = {}
    links: dict[str, dict] = {"uplink": {}, "downlink": {}}
    for key, value in table.items():
        if key in ("both", "uplink", "downlink"):
            if not isinstance(value, dict):
                raise ConfigError(
                    f"{where}.{key}", "must be a table", f"keys: {', '.join(sorted(_LINK_KEYS))}"
                )
            bad = sorted(set(value) - _LINK_KEYS)
            if bad:
                raise ConfigError(
                    f"{where}.{key}.{bad[0]}", "unknown key", f"known: {', '.join(sorted(_LINK_KEYS))}"
                )
            for d in ("uplink", "downlink") if key == "both" else (key,):
                for k, v in value.items():
                    if key == "both":
                        links[d].setdefault(k, v)
                    else:
                        links[d][k] = v
        elif key in _TOP_KEYS:
            kw[key] = tuple(value) if isinstance(value, list) else value
        else:
            raise ConfigError(
                f"{where}.{key}",
                "unknown key",
                f"known: both, uplink, downlink, {', '.join(sorted(_TOP_KEYS))}",
            )
    # a direction's own keys beat `both`: re-apply them
    for d in ("uplink", "downlink"):
        own = table.get(d, {})
        links[d].update(own)
    try:
        return FaultConfig(
            uplink=LinkFaults(**links["uplink"]), downlink=LinkFaults(**links["downlink"]), **kw
        )
    except TypeError as exc:
        raise ConfigError(where, str(exc)) from None


def parse_fault_flags(items: list[str], seed: int = 0) -> FaultConfig:
    """``--fault KEY=VALUE`` items: KEY is a `FaultConfig` field, or ``DIR.FIELD`` with DIR in
    both/uplink/downlink and FIELD a `LinkFaults` field; vectors as comma lists."""
    table: dict = {"seed": seed}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep:
            raise ConfigError("--fault", f"{item!r} is not KEY=VALUE", "e.g. --fault both.loss_pct=10")
        vals = raw.split(",")
        try:
            nums = [float(v) for v in vals]
        except ValueError:
            raise ConfigError("--fault", f"{key}: {raw!r} is not a number (or a comma list)") from None
        value = nums[0] if len(nums) == 1 else nums
        if key == "seed":
            value = int(nums[0])
        d, dot, sub = key.partition(".")
        if dot:
            table.setdefault(d, {})[sub] = value
        else:
            table[key] = value
    return faults_from_mapping(table, where="--fault")
