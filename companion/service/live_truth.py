"""The sim's truth scored while the run goes on, so that a stop reads only its last second.

Reading a long run's truth CSV and scoring it at the stop is O(run): 107,677 rows after a 1-hour soak at
x15 took seconds on a busy machine, and a SIGTERM must end the run within one. :class:`LiveTruth` tails
the file as the sim writes it (``poll()``, once a wall second from the service's loop) and scores it in
chunks of complete time steps, with the report's own functions (``score(Truth)`` and the estimator error
against the recorder's estimates); :meth:`LiveTruth.finish` reads what is left and returns the same
figures as scoring the whole file at the end:

* the score is per step (a step counts when the network is connected at its start, ``dt`` = the grid
  period), so chunks that share their boundary step add up exactly: every ``*_s`` figure and
  ``scored_steps`` are summed, ``ratio`` = ``connected_s / ideal_s`` and ``ratio_<x>`` =
  ``connected_s / ideal_<x>_s`` recomputed. ``key()`` names what the score depends on (radio range and
  mode, which a parameter may change during the run): a chunk scored under another key than the one in
  force at the end makes :meth:`finish` return None, and the caller scores the whole file as before;
* the estimator error (RMSE of the recorded estimates against the truth interpolated at their times) is
  summed per vehicle as squared errors and counts, over every estimate recorded (the recorder later thins
  its series; the figure then covers more estimates than a computation at the end would).

The scoring can be heavy (several relays: the k-relay ideal's search and exact tests, 0.35 s for one
64-step chunk at 3 km on this machine), and the loop that reads the truth also streams guidance: a PX4
relay falls back from OFFBOARD after a 1 s (vehicle) gap, 50 ms of wall at x20. So with an ``executor``
(the service gives it a one-process pool) the chunks are scored there: ``poll()`` submits a chunk and
collects the results that are ready, never waiting; at most ``max_inflight`` chunks are out, and steps
that come meanwhile wait for the next (larger) chunk, so nothing is dropped. :meth:`LiveTruth.finish`
waits for them. ``scorer()`` gives the score in force at the time, a picklable callable then.

Memory is bounded by what the sim is ahead of the service: truth steps wait only until the recorder has
passed them (``recorded_until()``, truth time: by default the time of its latest estimate), at most
``max_pending_steps`` (oldest dropped, counted).
"""

from __future__ import annotations

import asyncio
import bisect
import csv
import io
import logging
import math
import time
from collections.abc import Callable
from concurrent.futures import Executor, Future
from pathlib import Path
from typing import Any

import numpy as np

from companion.service.report import Recorder, Truth

log = logging.getLogger("companion.service")

Step = tuple[float, dict[int, tuple[float, float]]]
CHUNK_STEPS = 64  # complete truth steps per scored chunk (one vectorised pass)
MAX_PENDING_STEPS = 20_000
POLL_WALL_S = 1.0
FINISH_WAIT_S = 5.0  # wall seconds finish() waits for the chunks out (then: score the whole file)


class LiveTruth:
    """See the module docstring. ``path``: the sim's truth CSV (it may not exist yet)."""

    def __init__(
        self,
        path: str | Path,
        *,
        scorer: Callable[[], Callable[[Truth], dict[str, Any]]],
        key: Callable[[], Any],
        recorder: Recorder,
        recorded_until: Callable[[], float] | None = None,
        chunk_steps: int = CHUNK_STEPS,
        max_pending_steps: int = MAX_PENDING_STEPS,
        max_read_bytes: int = 4 << 20,
        executor: Executor | None = None,
        max_inflight: int = 2,
    ) -> None:
        self.path = Path(path)
        self._scorer, self._key = scorer, key
        self.executor = executor
        self.max_inflight = max(1, max_inflight)
        self._inflight: list[tuple[Any, Future[dict[str, Any]]]] = []  # (key, result), oldest first
        self.recorder = recorder
        self._recorded_until = recorded_until or self._latest_estimate
        self.chunk_steps = max(2, chunk_steps)
        self.max_pending_steps = max_pending_steps
        self.max_read_bytes = max_read_bytes
        self._offset = 0
        self._buf = b""
        self._cols: tuple[int, int, int, int, int | None] | None = None  # t, sysid, x, y, role
        self.roles: dict[int, str] = {}
        self._vehicles: frozenset[int] | None = None  # the sysids of a complete step (the first one's)
        self._open: Step | None = None  # the step being read (rows of a later t close it)
        self._unscored: list[Step] = []  # complete steps; [0] is the last scored one (chunks share it)
        self._pending: list[Step] = []  # complete steps the estimator error has not passed yet
        self._est_t = -math.inf  # truth time up to which recorded estimates were compared
        self.totals: dict[str, float] = {}
        self.keys: set[Any] = set()
        self._last: dict[str, Any] = {}
        self.sq_m2: dict[str, float] = {}  # vehicle -> summed squared error (m^2)
        self.n: dict[str, int] = {}
        self.steps = 0
        self.bad_rows = 0
        self.dropped_steps = 0
        self.failed = ""  # why live scoring stopped (then finish() returns None: score the whole file)

    async def run(self, period_wall_s: float = POLL_WALL_S) -> None:
        """Poll every ``period_wall_s`` of wall time until cancelled; an error ends live scoring only."""
        while not self.failed:
            try:
                self.poll()
            except Exception as exc:  # never the run's end: the report scores the whole file instead
                self.failed = f"{type(exc).__name__}: {exc}"
                log.warning("live truth scoring stopped (the report scores the whole file): %s", self.failed)
                return
            await asyncio.sleep(period_wall_s)

    def _latest_estimate(self) -> float:
        """Truth time of the recorder's latest estimate: every earlier one is recorded (in time order)."""
        t = self.recorder.estimates.times_s()
        return float(t[-1]) if t.size else -math.inf

    # --- reading ----------------------------------------------------------------------------------------
    def poll(self) -> int:
        """Read what was appended, score full chunks, compare passed estimates; the new complete steps."""
        new = self._read()
        self._collect(block=False)
        if len(self._unscored) > self.chunk_steps and len(self._inflight) < self.max_inflight:
            self._score_chunk()  # all of them in one vectorised pass
        self._compare(self._recorded_until())
        return new

    def _read(self) -> int:
        try:
            with self.path.open("rb") as fh:
                fh.seek(self._offset)
                data = fh.read(self.max_read_bytes)
        except OSError:
            return 0
        self._offset += len(data)
        text = self._buf + data
        end = text.rfind(b"\n") + 1
        self._buf = text[end:]
        before = self.steps
        for row in csv.reader(io.StringIO(text[:end].decode("utf-8", "replace"))):
            if row:
                self._row(row)
        return self.steps - before

    def _row(self, row: list[str]) -> None:
        cols = self._cols
        if cols is None:
            c = {name: i for i, name in enumerate(row)}
            if not {"t_s", "sysid", "x_m", "y_m"} <= c.keys():
                self.bad_rows += 1
                return
            self._cols = (c["t_s"], c["sysid"], c["x_m"], c["y_m"], c.get("role"))
            return
        i_t, i_s, i_x, i_y, i_role = cols
        try:
            t, sysid, xy = float(row[i_t]), int(row[i_s]), (float(row[i_x]), float(row[i_y]))
        except (IndexError, ValueError):
            self.bad_rows += 1
            return
        if sysid not in self.roles:
            self.roles[sysid] = (row[i_role] if i_role is not None and i_role < len(row) else "") or "unknown"
        step = self._open
        if step is not None and t != step[0]:
            self._close(step)
            step = None
        if step is None:
            step = self._open = (t, {})
        step[1][sysid] = xy

    def _close(self, step: Step) -> None:
        self._open = None
        if self._vehicles is None:
            self._vehicles = frozenset(step[1])
        if not self._vehicles <= step[1].keys():
            return  # a partial step (the file's writer stopped mid-step): not on the grid
        self.steps += 1
        self._unscored.append(step)
        self._pending.append(step)
        if len(self._pending) > self.max_pending_steps:
            del self._pending[0]
            self.dropped_steps += 1

    # --- scoring ----------------------------------------------------------------------------------------
    def _truth(self, steps: list[Step]) -> Truth:
        t = np.array([s[0] for s in steps])
        vehicles = sorted(self._vehicles or ())
        pos = {v: np.array([s[1][v] for s in steps], dtype=float) for v in vehicles}
        return Truth(t, pos, {v: self.roles.get(v, "unknown") for v in vehicles})

    def _score_chunk(self) -> None:
        steps = self._unscored
        if len(steps) < 2:
            return
        key = self._key()
        score, truth = self._scorer(), self._truth(steps)
        self._unscored = [steps[-1]]
        if self.executor is None:
            self._add(key, score(truth))
        else:
            self._inflight.append((key, self.executor.submit(score, truth)))

    def _collect(self, block: bool) -> None:
        """Add the results of the chunks scored elsewhere, in order: those ready (all, with ``block``, within
        ``FINISH_WAIT_S`` of wall: a TimeoutError then, as any error, ends live scoring)."""
        deadline = time.monotonic() + FINISH_WAIT_S
        while self._inflight and (block or self._inflight[0][1].done()):
            key, fut = self._inflight.pop(0)
            self._add(key, fut.result(timeout=max(0.0, deadline - time.monotonic())))

    def _add(self, key: Any, res: dict[str, Any]) -> None:
        self.keys.add(key)
        for k, v in res.items():
            if ((k.endswith("_s") and k != "step_s") or k == "scored_steps") and isinstance(v, int | float):
                self.totals[k] = self.totals.get(k, 0.0) + float(v)
        self._last = res

    def _compare(self, until_s: float) -> None:
        """Compare the recorded estimates up to truth time ``until_s`` with the truth interpolated."""
        steps = self._pending
        if len(steps) < 2:
            return
        t1 = min(until_s, steps[-1][0])
        est = self.recorder.estimates
        times = est.times_s()
        lo = int(np.searchsorted(times, self._est_t, side="left"))
        hi = int(np.searchsorted(times, t1, side="left"))
        if hi > lo:
            ts = np.array([s[0] for s in steps])
            for key, txy in est.by_key(lo, hi).items():
                vid = str(key)
                a = txy[ts[0] <= txy[:, 0]]
                if not (vid.isdigit() and int(vid) in (self._vehicles or ())) or not len(a):
                    continue
                xy = np.array([s[1][int(vid)] for s in steps], dtype=float)
                ex = a[:, 1] - np.interp(a[:, 0], ts, xy[:, 0])
                ey = a[:, 2] - np.interp(a[:, 0], ts, xy[:, 1])
                self.sq_m2[vid] = self.sq_m2.get(vid, 0.0) + float(np.sum(ex * ex + ey * ey))
                self.n[vid] = self.n.get(vid, 0) + len(a)
        self._est_t = max(self._est_t, t1)
        keep = bisect.bisect_right([s[0] for s in steps], self._est_t) - 1  # the step at or before it
        if keep > 0:
            del steps[:keep]

    # --- the end ------------------------------------------------------------------------------------------
    def finish(self) -> tuple[dict[str, Any], dict[str, Any]] | None:
        """Read the rest, score it; (score, estimator error) as at the end of a run, or None when the
        score's key changed during the run or live scoring failed (then score the whole file)."""
        if self.failed:
            return None
        self._read()
        if self._buf.strip():
            row = next(csv.reader(io.StringIO(self._buf.decode("utf-8", "replace"))), [])
            self._buf = b""
            if row:
                self._row(row)
        if self._open is not None:
            self._close(self._open)
        try:
            self._score_chunk()
            self._collect(block=True)
        except Exception as exc:  # a scoring error (here or in the executor): score the whole file
            self.failed = f"{type(exc).__name__}: {exc}"
            log.warning("live truth scoring stopped (the report scores the whole file): %s", self.failed)
            return None
        self._compare(math.inf)
        self._est_closed()
        if self.keys and self.keys != {self._key()}:
            return None
        return self.score(), self.estimator()

    def _est_closed(self) -> None:
        """Estimates stamped exactly at the last truth step (the whole-file computation includes them)."""
        steps = self._pending
        if not steps:
            return
        t_end = steps[-1][0]
        est = self.recorder.estimates
        times = est.times_s()
        lo = int(np.searchsorted(times, t_end, side="left"))
        hi = int(np.searchsorted(times, t_end, side="right"))
        for _t, key, x, y in est.rows(lo, hi):
            vid = str(key)
            if vid.isdigit() and int(vid) in steps[-1][1]:
                tx, ty = steps[-1][1][int(vid)]
                self.sq_m2[vid] = self.sq_m2.get(vid, 0.0) + (x - tx) ** 2 + (y - ty) ** 2
                self.n[vid] = self.n.get(vid, 0) + 1

    def score(self) -> dict[str, Any]:
        out: dict[str, Any] = {"connected_s": None, "ideal_s": None, "ratio": None, "scored_steps": 0}
        if not self.totals:
            return out
        out.update(self._last)
        out.update({k: (int(v) if k == "scored_steps" else v) for k, v in self.totals.items()})
        for k in list(out):
            if k == "ratio" or k.startswith("ratio_"):
                den = out.get("ideal_s" if k == "ratio" else "ideal_" + k[len("ratio_") :] + "_s")
                con = out.get("connected_s")
                out[k] = con / den if isinstance(den, float) and den > 0 and con is not None else None
        return out

    def estimator(self) -> dict[str, Any]:
        rmse = {k: math.sqrt(self.sq_m2[k] / n) for k, n in self.n.items() if n}
        total = sum(self.n.values())
        every = math.sqrt(sum(self.sq_m2.values()) / total) if total else None
        return {"rmse_m": every, "per_vehicle_rmse_m": rmse}
