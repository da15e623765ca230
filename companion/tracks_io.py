"""``--tracks FILE.csv``: tracker trajectories as CSV, read into :class:`~companion.core.tracks.Tracks`.

Format: a header line, then one row per (time, vehicle) with at least the columns

    t_s,vehicle,x_m,y_m

``t_s`` seconds, ``vehicle`` any non-empty name, ``x_m``/``y_m`` local east/north metres. Extra columns are
allowed and ignored. Rows of different vehicles may come in any order (grouped by vehicle or by time), but
each vehicle's own rows must go forward in time. Every vehicle must be sampled on the same uniform time
grid (at least 2 samples) and there must be at least 2 vehicles. Velocities are derived by differences
(:meth:`Tracks.from_positions`). Vehicles keep the order of their first appearance.

Every problem raises :class:`~companion.errors.TracksFileError` naming the file, the line (1-based, the
header is line 1) and the field.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.core.tracks import GRID_RTOL, Tracks
from companion.errors import TracksFileError

REQUIRED_COLUMNS = ("t_s", "vehicle", "x_m", "y_m")


@dataclass
class _Vehicle:
    times: list[float] = field(default_factory=list)
    xy: list[tuple[float, float]] = field(default_factory=list)
    lines: list[int] = field(default_factory=list)
    seen: dict[float, int] = field(default_factory=dict)


def _number(path: str, line: int, name: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise TracksFileError(path, f"not a number: {text.strip()!r}", line=line, field=name) from None
    if not math.isfinite(value):
        raise TracksFileError(path, f"value must be finite, got {text.strip()!r}", line=line, field=name)
    return value


def _read_rows(path: str) -> dict[str, _Vehicle]:
    try:
        handle = open(path, newline="", encoding="utf-8")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise TracksFileError(path, f"cannot read tracks file: {exc.strerror or exc}") from exc
    vehicles: dict[str, _Vehicle] = {}
    with handle:
        reader = csv.reader(handle)
        try:
            header = next(reader, None)
            while header is not None and not any(cell.strip() for cell in header):
                header = next(reader, None)
            if header is None:
                raise TracksFileError(path, "empty file: expected a header 't_s,vehicle,x_m,y_m'")
            header_line = reader.line_num
            names = [h.strip() for h in header]
            col: dict[str, int] = {}
            for name in REQUIRED_COLUMNS:
                if names.count(name) > 1:
                    raise TracksFileError(path, "column appears more than once", line=header_line, field=name)
                if name not in names:
                    raise TracksFileError(
                        path,
                        f"missing column (header has {', '.join(names) or 'nothing'})",
                        line=header_line,
                        field=name,
                    )
                col[name] = names.index(name)
            for row in reader:
                line = reader.line_num
                if not any(cell.strip() for cell in row):
                    continue
                for name in REQUIRED_COLUMNS:
                    if col[name] >= len(row) or not row[col[name]].strip():
                        raise TracksFileError(path, "missing value", line=line, field=name)
                vid = row[col["vehicle"]].strip()
                t = _number(path, line, "t_s", row[col["t_s"]])
                x = _number(path, line, "x_m", row[col["x_m"]])
                y = _number(path, line, "y_m", row[col["y_m"]])
                veh = vehicles.setdefault(vid, _Vehicle())
                if t in veh.seen:
                    raise TracksFileError(
                        path,
                        f"duplicate row for vehicle {vid!r} at {t:g} s (also on line {veh.seen[t]})",
                        line=line,
                        field="t_s",
                    )
                if veh.times and t < veh.times[-1]:
                    raise TracksFileError(
                        path,
                        f"time goes backwards for vehicle {vid!r}: {t:g} s after {veh.times[-1]:g} s "
                        f"on line {veh.lines[-1]}",
                        line=line,
                        field="t_s",
                    )
                veh.seen[t] = line
                veh.times.append(t)
                veh.xy.append((x, y))
                veh.lines.append(line)
        except csv.Error as exc:
            raise TracksFileError(path, f"malformed CSV: {exc}", line=reader.line_num) from exc
        except UnicodeDecodeError as exc:
            raise TracksFileError(path, f"not UTF-8 text: {exc.reason}") from exc
    return vehicles


def _check_grid(path: str, vid: str, veh: _Vehicle) -> None:
    t = np.asarray(veh.times)
    if t.size < 2:
        raise TracksFileError(
            path, f"vehicle {vid!r} has {t.size} sample; need at least 2", line=veh.lines[0], field="t_s"
        )
    step = t[1] - t[0]
    bad = np.abs(np.diff(t) - step) > GRID_RTOL * step
    if np.any(bad):
        k = int(np.argmax(bad)) + 1
        raise TracksFileError(
            path,
            f"time grid of vehicle {vid!r} is not uniform: step {t[k] - t[k - 1]:g} s where the first step "
            f"is {step:g} s",
            line=veh.lines[k],
            field="t_s",
        )


def load_tracks_csv(path: str | Path) -> Tracks:
    """Read a ``t_s,vehicle,x_m,y_m`` CSV (see the module docstring); raise TracksFileError on bad input."""
    p = str(path)
    vehicles = _read_rows(p)
    if not vehicles:
        raise TracksFileError(p, "no data rows after the header", line=1)
    if len(vehicles) < 2:
        only = next(iter(vehicles))
        raise TracksFileError(p, f"need at least 2 trackers, found 1 ({only!r})", field="vehicle")
    items = list(vehicles.items())
    ref_id, ref = items[0]
    _check_grid(p, ref_id, ref)
    t_ref = np.asarray(ref.times)
    step = (t_ref[-1] - t_ref[0]) / (t_ref.size - 1)
    for vid, veh in items[1:]:
        t = np.asarray(veh.times)
        n = min(t.size, t_ref.size)
        off = np.abs(t[:n] - t_ref[:n]) > GRID_RTOL * step
        if np.any(off):
            k = int(np.argmax(off))
            raise TracksFileError(
                p,
                f"vehicles on different time grids: sample {k + 1} of {vid!r} is at {t[k]:g} s, of "
                f"{ref_id!r} at {t_ref[k]:g} s",
                line=veh.lines[k],
                field="t_s",
            )
        if t.size != t_ref.size:
            longer, other = (veh, ref_id) if t.size > t_ref.size else (ref, vid)
            raise TracksFileError(
                p,
                f"vehicles on different time grids: {vid!r} has {t.size} samples, {ref_id!r} has "
                f"{t_ref.size}; {other!r} has no sample for this time",
                line=longer.lines[n],
                field="t_s",
            )
    pos = np.array([veh.xy for _, veh in items], dtype=float)
    return Tracks.from_positions(t_ref, [vid for vid, _ in items], pos)


def save_tracks_csv(tracks: Tracks, path: str | Path) -> None:
    """Write ``tracks`` as ``t_s,vehicle,x_m,y_m`` rows (time-major, exact float round trip).

    Velocities are not written: :func:`load_tracks_csv` derives them from the positions.
    """
    p = Path(path)
    try:
        with p.open("w", newline="", encoding="utf-8") as handle:
            w = csv.writer(handle, lineterminator="\n")
            w.writerow(REQUIRED_COLUMNS)
            for k, t in enumerate(tracks.t_s):
                for i, name in enumerate(tracks.names):
                    x, y = tracks.pos_m[i, k]
                    w.writerow((repr(float(t)), name, repr(float(x)), repr(float(y))))
    except OSError as exc:
        raise TracksFileError(str(p), f"cannot write tracks file: {exc.strerror or exc}") from exc
