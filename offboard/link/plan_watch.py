"""Watching the autopilot's plan in flight: MISSION_CURRENT's plan ids -> fence re-downloads.

Pure, like `offboard.link.mission_protocol` (whose `MissionClient` it drives): the caller passes
the time, every MISSION_CURRENT's ids (`on_mission_current`), every other mission-protocol
message (`on_message`) and calls `tick` between messages; it sends what each call returns, in
order, and applies the fences `take_fence` hands it. Nothing here blocks: a download is a few
messages interleaved with the caller's own traffic (the daemon's 100 Hz setpoint stream).

PX4 announces a changed plan through MISSION_CURRENT (sent at 1 Hz and at once after a change)
with the plan identities `mission_id` / `fence_id` / `rally_points_id` (MAVLink 2 extensions; the
same values as the plan's MISSION_COUNT.opaque_id). The rules:

* `fence_id` different from the fence the caller has -> download the fence (one download at a
  time; an id announced while one runs is fetched after it, unless the finished download already
  has it). A `fence_id` the caller already has (stale, or changed back) triggers nothing.
* a fence download whose MISSION_COUNT.opaque_id equals the fence already held (the plan changed
  back meanwhile) is dropped; one with opaque_id 0 (an autopilot that sends none) takes the
  announced id.
* a failed download is logged; the next MISSION_CURRENT (1 s later) starts it again, since the
  announced id is still not the one held. `stale_s(now_s)` says for how long an announced fence
  has not been in force (0 when none is outstanding), so the caller can stop flying on a fence
  it knows to be out of date (the daemon holds after `fence_stale_s`).
* `mission_id` different from the mission the flight started with -> refused: one log line per
  new id (the flight continues on the plan it started; MISSION_CURRENT's id going back to the
  flown plan's id re-arms the line).
"""

from __future__ import annotations

from offboard.link.messages import MAVLinkMessage
from offboard.link.mission_protocol import (
    MISSION_TYPE_FENCE,
    MissionClient,
    MissionTransferConfig,
    TransferResult,
)


class PlanWatcher:
    """`mission_id` / `fence_id`: the ids of the plan the caller flies (its download's
    MISSION_COUNT.opaque_id). `events`: (now_s, text) lines for the log; the caller drains it."""

    def __init__(
        self, mission_id: int, fence_id: int, config: MissionTransferConfig = MissionTransferConfig()
    ) -> None:
        self.mission_id = mission_id
        self.fence_id = fence_id
        self.client = MissionClient(config)
        self.events: list[tuple[float, str]] = []
        self.downloads_started = 0
        self._wanted_fence_id: int | None = None  # announced, not held, not being fetched
        self._fetching_id: int | None = None  # the announced id the running download is for
        self._refused_mission_id: int | None = None
        self._ready: TransferResult | None = None
        #: when a fence id other than the one held was first announced (None: none outstanding)
        self._outstanding_since_s: float | None = None
        self.outstanding_fence_id: int | None = None
        #: the failed downloads of the outstanding fence, and why the last one failed
        self.failed_downloads = 0
        self.last_error = ""

    @property
    def busy(self) -> bool:
        return self.client.busy

    def on_mission_current(self, mission_id: int, fence_id: int, now_s: float) -> list[MAVLinkMessage]:
        """The plan ids of one MISSION_CURRENT."""
        if mission_id != self.mission_id:
            if mission_id != self._refused_mission_id:
                self._refused_mission_id = mission_id
                self.events.append(
                    (
                        now_s,
                        f"mission changed on the autopilot (id {self.mission_id}"
                        f" -> {mission_id}) during the flight: refused, the "
                        "flight continues on the plan it started with",
                    )
                )
        else:
            self._refused_mission_id = None
        if fence_id == self.fence_id:
            self._outstanding(None, now_s)
        else:
            self._outstanding(fence_id, now_s)
        if fence_id == self.fence_id or fence_id == self._fetching_id:
            if fence_id == self.fence_id:
                self._wanted_fence_id = None
            return []
        if self.client.busy:
            self._wanted_fence_id = fence_id
            return []
        return self._start(fence_id, now_s)

    def _outstanding(self, fence_id: int | None, now_s: float) -> None:
        if fence_id is None:
            self._outstanding_since_s = self.outstanding_fence_id = None
            self.failed_downloads, self.last_error = 0, ""
        elif self._outstanding_since_s is None:
            self._outstanding_since_s, self.outstanding_fence_id = now_s, fence_id

    def stale_s(self, now_s: float) -> float:
        """Seconds since a fence id other than the one held was first announced (0: none is
        outstanding). A download that succeeds, or the id going back to the held one, ends it."""
        return 0.0 if self._outstanding_since_s is None else now_s - self._outstanding_since_s

    def _start(self, fence_id: int, now_s: float) -> list[MAVLinkMessage]:
        self._wanted_fence_id = None
        self._fetching_id = fence_id
        self.downloads_started += 1
        self.events.append(
            (now_s, f"fence changed on the autopilot (id {self.fence_id} -> {fence_id}): downloading it")
        )
        return self.client.download(MISSION_TYPE_FENCE, now_s)

    def on_message(self, msg: MAVLinkMessage, now_s: float) -> list[MAVLinkMessage]:
        """Any mission-protocol message from the autopilot except MISSION_CURRENT."""
        if not self.client.busy:
            return []
        return self._after(self.client.on_message(msg, now_s), now_s)

    def tick(self, now_s: float) -> list[MAVLinkMessage]:
        if not self.client.busy:
            return []
        return self._after(self.client.tick(now_s), now_s)

    def next_deadline_s(self) -> float | None:
        return self.client.next_deadline_s()

    def _after(self, out: list[MAVLinkMessage], now_s: float) -> list[MAVLinkMessage]:
        c = self.client
        if c.busy:
            return out
        self.events.extend(c.events)
        c.events.clear()
        announced, self._fetching_id = self._fetching_id, None
        if c.error is not None:
            self.failed_downloads += 1
            self.last_error = str(c.error)
            self.events.append(
                (
                    now_s,
                    f"fence download failed ({c.error}); the previous fence "
                    "stays in force, retried at the next MISSION_CURRENT",
                )
            )
        elif c.result is not None:
            got = c.result.opaque_id or (announced if announced is not None else 0)
            if got == self.fence_id:
                self.events.append(
                    (now_s, f"downloaded fence has id {got}, the one already in force: nothing to change")
                )
            else:
                self.fence_id = got
                self._ready = TransferResult(
                    c.result.op, c.result.mission_type, c.result.items, got, c.result.retries
                )
            if self._wanted_fence_id is None or self._wanted_fence_id == self.fence_id:
                self._outstanding(None, now_s)
        wanted = self._wanted_fence_id
        if wanted is not None and wanted != self.fence_id:
            out = out + self._start(wanted, now_s)
        else:
            self._wanted_fence_id = None
        return out

    def take_fence(self) -> TransferResult | None:
        """The fence downloaded since the last call (its `opaque_id` is now `fence_id`), or
        None."""
        r, self._ready = self._ready, None
        return r
