"""Micro-benchmark of the MAVLink ingest path (udpin endpoint + MavCodec.decode) on one core.

    .venv/bin/python scripts/bench_mavlink_ingest.py --duration 3 --repeat 3 [--senders 1] [--json out.json]

A separate process blasts GLOBAL_POSITION_INT over loopback; this process receives and decodes. The
figure that matters is msgs_per_cpu_s (messages decoded per CPU second of the receiving process); the
goal of issue 5 is >= 20,000 msg/s. Keep runs short on a shared machine; the lead re-measures.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys

from companion.mavlink.blast import measure_ingest


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--duration", type=float, default=3.0, help="measured wall seconds per run")
    parser.add_argument("--repeat", type=int, default=3, help="runs; the median is reported")
    parser.add_argument("--senders", type=int, default=1, help="blaster processes")
    parser.add_argument("--json", help="write the runs and medians to this file")
    args = parser.parse_args(argv)
    runs = [asyncio.run(measure_ingest(args.duration, senders=args.senders)) for _ in range(args.repeat)]
    for r in runs:
        print(
            f"window {r.window_s:5.2f} s  decoded {r.messages:8d}  cpu {r.cpu_s:5.2f} s  "
            f"{r.msgs_per_s:9.0f} msg/s wall  {r.msgs_per_cpu_s:9.0f} msg/cpu-s  "
            f"(sent {r.datagrams_sent}, received {r.datagrams_received}, bad {r.bad_data})"
        )
    median_wall = statistics.median(r.msgs_per_s for r in runs)
    median_cpu = statistics.median(r.msgs_per_cpu_s for r in runs)
    print(f"median: {median_wall:.0f} msg/s wall, {median_cpu:.0f} msg per CPU-second (goal >= 20000)")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            out = {"runs": [r.as_dict() for r in runs], "median_msgs_per_s": median_wall}
            json.dump(out | {"median_msgs_per_cpu_s": median_cpu}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
