"""Loop marks: where in its tlog the live service planned and found vehicles stale, so that ``companion
replay --tlog`` does the same at the same points.

What a plan comes out as depends on what it was planned from - the fixes taken in before its snapshot, the
service time of the snapshot, which vehicles were stale - and a planner that keeps state (the joint
planner's programme, staged over cycles) goes on from there. The live service does these things when its
loop gets to them: a plan on a relay fix a few milliseconds after the slot, on the slot's timer late when the
loop was busy, none for slots missed while a long plan held the loop, a plan computed on a worker and applied
later; a stale check after the datagrams that queued while the loop was held (then nothing is stale). A
replay on its own grids of slots does them elsewhere - and finds the whole fleet stale in a gap the live loop
never saw - and a planner that keeps state may then choose differently for minutes.

So the live service writes marks into its own tlog, never sent on a link: ``began`` when it takes a plan's
snapshot, ``applied`` when the computed plan reaches the drivers, ``stale`` when a stale check found a
vehicle stale. A mark is a DEBUG_VECT from the companion (its system and component id), ``name`` "mark",
``time_usec`` the service time in microseconds, ``x`` the kind (:data:`BEGAN`, :data:`APPLIED`,
:data:`STALE`) and ``y`` the plan's number. It is logged with the stamp of the record logged just before it
(:meth:`~companion.mavlink.tlog.TlogWriter.write_after_last`), so the log's stamp-order sort keeps it right
after the record during (or after) whose handling it happened.

A replay of a log with marks (:mod:`companion.offline.tlog`) plans and checks staleness at the marks only:
before it handles a record it gives the marks that follow it to a :class:`MarkFeed`; the host's planning
chance takes a ``began`` mark there (and plans at its time, :meth:`~companion.service.mission.Mission.
begin_plan` forced); :class:`LogPlanRunner` computes at once and hands the plan back at its ``applied`` mark
- at once when that mark comes next, as in line. Marks left once the record is handled are played after it,
in order. A log without marks (an older log, another recorder's) is replayed on the replay's own grids.
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass, replace

from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.service.plan_runner import Done, Job, PlanOutcome, SyncPlanRunner

NAME = b"mark"
BEGAN, APPLIED, STALE = 0, 1, 2
KINDS = {BEGAN: "began", APPLIED: "applied", STALE: "stale"}


def loop_mark(kind: int, t_s: float, number: int = 0) -> MAVLinkMessage:
    """The DEBUG_VECT of one mark (module docstring) of ``kind`` at service time ``t_s``."""
    return mav.MAVLink_debug_vect_message(NAME, max(0, round(t_s * 1e6)), float(kind), float(number), 0.0)


@dataclass(frozen=True, slots=True)
class Mark:
    kind: int
    t_s: float
    number: int


def read_mark(msg: MAVLinkMessage) -> Mark | None:
    """The mark ``msg`` carries, or None (another message, or a DEBUG_VECT of another name or kind)."""
    if msg.get_msgId() != mav.MAVLINK_MSG_ID_DEBUG_VECT:
        return None
    name = msg.name if isinstance(msg.name, bytes) else str(msg.name).encode()
    if name.rstrip(b"\0") != NAME or msg.x not in KINDS:
        return None
    return Mark(int(msg.x), msg.time_usec / 1e6, int(msg.y))


class MarkFeed:
    """The marks that follow the record being replayed (module docstring); ``counts``: the marks taken by
    kind (``marks_began`` ...) and ``marks_unmatched`` (an ``applied`` mark with no plan held, or a plan
    still held at the end of the log)."""

    def __init__(self) -> None:
        self.pending: deque[Mark] = deque()
        self.counts: Counter[str] = Counter()

    def take(self, kind: int) -> Mark | None:
        """The next pending mark if it is of ``kind`` (then no longer pending), else None."""
        if self.pending and self.pending[0].kind == kind:
            self.counts[f"marks_{KINDS[kind]}"] += 1
            return self.pending.popleft()
        return None

    def take_began(self) -> float | None:
        """The host's planning chance: the time of the plan the live service began here, or None."""
        mark = self.take(BEGAN)
        return None if mark is None else mark.t_s


class LogPlanRunner(SyncPlanRunner):
    """The replay's runner for a log with marks: computes at once, hands the plan back at its ``applied``
    mark (:meth:`apply_next` when the replay reaches it; at once when it is the next mark of ``feed``);
    never busy, nothing to start or stop (the in-line runner's)."""

    def __init__(self, feed: MarkFeed) -> None:
        super().__init__()
        self.feed = feed
        self._held: deque[tuple[PlanOutcome, Done]] = deque()

    def submit(self, t_s: float, job: Job, done: Done) -> None:
        try:
            out = PlanOutcome(job(), None, t_s)
        except Exception as exc:  # no `applied` mark follows a plan that failed live: counted at once
            done(PlanOutcome((), exc, t_s))
            return
        self._held.append((out, done))
        mark = self.feed.take(APPLIED)
        if mark is not None:
            self.apply_next(mark.t_s)

    def apply_next(self, t_s: float) -> None:
        """The held plan the ``applied`` mark at ``t_s`` stands for, handed back stamped ``t_s``."""
        if not self._held:
            self.feed.counts["marks_unmatched"] += 1
            return
        out, done = self._held.popleft()
        done(replace(out, t_s=t_s))

    def finish(self) -> None:
        """The end of the log: a plan still held was never applied live (a stop interrupted it)."""
        self.feed.counts["marks_unmatched"] += len(self._held)
        self._held.clear()
