"""``companion bench soak``: a long run of the real service, then SIGTERM - does memory stay flat, does it
stop in time, and is what it recorded complete?

``companion run PROFILE --sim --speedup K --tlog ... --report ...`` is started as a child process (exactly
what a user runs), its resident set size (``VmRSS`` from ``/proc/PID/status``, the service process only:
the sim vehicles run in a process of their own) sampled every ``--sample-s`` wall seconds for ``--wall-s``
wall seconds. Then SIGTERM: the time until the process has exited is the stop time (goal: under 1 s), and
the tlog is read back to its last record (not truncated) and the report parsed (it has the run's ratio).

"Flat" is judged over the last half of the run: the growth (end - middle, MB) and the least-squares slope
(MB per wall hour) over those samples. The figure (``--figure``) shows RSS over wall time with that half
shaded; the JSON (``--json``) keeps every sample.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from companion.errors import InputError, ParameterError

HELP = "soak: the live service's RSS over a long accelerated run, then SIGTERM (stop time, tlog, report)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", default="ci", help="profile flown with its sim vehicles (default ci)")
    p.add_argument("--wall-s", type=float, default=3600.0, help="wall seconds before SIGTERM (default 1 h)")
    p.add_argument("--speedup", type=float, default=15.0, help="vehicle speed-up (default 15)")
    p.add_argument("--sample-s", type=float, default=5.0, help="wall seconds between RSS samples")
    p.add_argument("--out", default="out/soak", help="directory for the tlog, report and log")
    p.add_argument("--json", default="out/bench_soak.json", help="where to save the results")
    p.add_argument("--figure", default="docs/img/soak_rss.png", help="RSS over time (PNG)")
    p.add_argument(
        "--set",
        metavar="FIELD=VALUE",
        action="append",
        default=[],
        help="profile override passed to `companion run` (repeatable)",
    )


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _slope_mb_per_h(samples: list[tuple[float, float]]) -> float | None:
    if len(samples) < 3:
        return None
    import numpy as np

    a = np.array(samples)
    return float(np.polyfit(a[:, 0] / 3600.0, a[:, 1], 1)[0])


def _check_outputs(tlog: Path, report: Path) -> dict[str, Any]:
    from companion.mavlink.tlog import read_tlog

    out: dict[str, Any] = {}
    try:
        reader = read_tlog(tlog)
        last = None
        for t, _msg in reader:
            last = t
        out.update(
            tlog_records=reader.stats.records,
            tlog_truncated=reader.stats.truncated,
            tlog_skipped_bytes=reader.stats.skipped_bytes,
            tlog_last_unix_s=last,
        )
    except InputError as exc:
        out["tlog_error"] = str(exc)
    try:
        rep = json.loads(report.read_text(encoding="utf-8"))
        out.update(
            report_ok=True,
            ratio=rep.get("ratio"),
            vehicle_s=rep.get("duration_s"),
            signal_to_report_s=rep.get("signal_to_report_s"),  # the stop inside the service
            stop_phases_s=rep.get("stop_phases_s"),  # where it went (cumulative s since the signal)
            fell_behind=(rep.get("health") or {}).get("episode_count"),
            vehicle_clock_rate=(rep.get("health") or {}).get("clock_rate_mismatch"),
        )
    except (OSError, ValueError) as exc:
        out.update(report_ok=False, report_error=str(exc))
    return out


def _figure(path: Path, samples: list[tuple[float, float]], res: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [s[0] / 60.0 for s in samples]
    m = [s[1] for s in samples]
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(t, m, lw=1.2, label="service RSS")
    half = res["wall_s"] / 120.0
    ax.axvspan(half, t[-1] if t else half, color="tab:green", alpha=0.12, label="last half")
    ax.set_xlabel("wall time (min)")
    ax.set_ylabel("RSS (MB)")
    growth = res.get("rss_growth_last_half_mb")
    ax.set_title(
        f"companion bench soak: {res['profile']} at x{res['speedup']:g}, {res['wall_s'] / 60:.0f} min wall; "
        f"last half {growth:+.2f} MB"
        if growth is not None
        else "companion bench soak"
    )
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    if not (args.wall_s > 0 and args.speedup > 0 and args.sample_s > 0):
        raise ParameterError("--wall-s/--speedup/--sample-s", "must all be > 0")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tlog, report, log = out / "soak.tlog", out / "report.json", out / "service.log"
    for f in (tlog, report):
        f.unlink(missing_ok=True)
    duration = args.wall_s * args.speedup * 4  # never ends by itself: SIGTERM ends it
    cmd = [
        sys.executable, "-m", "companion", "run", args.profile, "--sim", "--speedup", f"{args.speedup:g}",
        "--duration", f"{duration:g}", "--no-console", "--tlog", str(tlog), "--report", str(report),
        *[a for item in args.set for a in ("--set", item)],
    ]  # fmt: skip
    print("running:", " ".join(cmd), flush=True)
    samples: list[tuple[float, float]] = []
    with open(log, "w", encoding="utf-8") as logf:
        proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT)
        t0 = time.monotonic()
        try:
            while (el := time.monotonic() - t0) < args.wall_s and proc.poll() is None:
                rss = _rss_mb(proc.pid)
                if rss is not None:
                    samples.append((el, rss))
                time.sleep(min(args.sample_s, max(0.0, args.wall_s - el)))
            died = proc.poll()
            t_term = time.monotonic()
            if died is None:
                proc.send_signal(signal.SIGTERM)
            try:
                rc = proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                rc = proc.wait()
            stop_s = time.monotonic() - t_term
        finally:
            if proc.poll() is None:
                proc.kill()
    wall = samples[-1][0] if samples else 0.0
    last_half = [s for s in samples if s[0] >= wall / 2]
    res: dict[str, Any] = {
        "profile": args.profile,
        "speedup": args.speedup,
        "wall_s": wall,
        "exited_early": died is not None,
        "returncode": rc,
        "stop_s": stop_s if died is None else None,
        "rss_start_mb": samples[0][1] if samples else None,
        "rss_mid_mb": last_half[0][1] if last_half else None,
        "rss_end_mb": samples[-1][1] if samples else None,
        "rss_max_mb": max((s[1] for s in samples), default=None),
        "rss_growth_last_half_mb": (last_half[-1][1] - last_half[0][1]) if last_half else None,
        "slope_last_half_mb_per_h": _slope_mb_per_h(last_half),
        **_check_outputs(tlog, report),
        "command": " ".join(cmd),
        "samples": [[round(t, 1), round(m, 2)] for t, m in samples],
    }
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(res, indent=2) + "\n", encoding="utf-8")
    if samples:
        _figure(Path(args.figure), samples, res)
    stop = "-" if res["stop_s"] is None else f"{res['stop_s']:.2f} s"
    print(
        f"soak: {wall:.0f} s wall at x{args.speedup:g}: RSS {res['rss_start_mb'] or 0:.1f} -> "
        f"{res['rss_mid_mb'] or 0:.1f} -> {res['rss_end_mb'] or 0:.1f} MB, last half "
        f"{res['rss_growth_last_half_mb'] or 0:+.2f} MB ({res['slope_last_half_mb_per_h'] or 0:+.2f} MB/h); "
        f"SIGTERM -> exit {stop} (report written {res.get('signal_to_report_s')} s after it; rc {rc}); "
        f"tlog {res.get('tlog_records', 0)} records, truncated "
        f"{res.get('tlog_truncated')}; report ok {res.get('report_ok')}, ratio {res.get('ratio')}"
    )
    print(
        f"stop phases (s since SIGTERM): {res.get('stop_phases_s')}; the service fell behind "
        f"{res.get('fell_behind')} time(s), vehicle clock x{res.get('vehicle_clock_rate') or args.speedup:g}"
    )
    print(f"saved {args.json}" + (f" and {args.figure}" if samples else ""))
    if died is not None:
        print(f"the service exited early (rc {died}): see {log}", file=sys.stderr)
        return 1
    return 0
