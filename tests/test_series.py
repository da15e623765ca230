"""The report's bounded series: thinning keeps every kept row in time order and covers the whole run, and
the storage never grows after construction."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from companion.service.report import Recorder
from companion.service.series import KeyedSeries, Series


@given(n=st.integers(0, 400), cap=st.integers(16, 40))
def test_thinned_rows_are_every_stride_th_call(n: int, cap: int) -> None:
    s = Series(cap, 2)
    for i in range(n):
        s.add(float(i), -float(i))
    a = s.array
    assert len(a) < s.max_samples
    # what is kept is exactly the calls 0, stride, 2*stride, ... made so far
    assert a[:, 0].tolist() == [float(i) for i in range(0, n, s.stride)]
    assert (a[:, 1] == -a[:, 0]).all()
    if n >= cap:
        assert s.stride >= 2


def test_storage_is_allocated_once() -> None:
    s = Series(32, 3)
    buf = s._a
    for i in range(10_000):
        s.add(i, i, i)
    assert s._a is buf and s._a.shape == (32, 3)
    assert math.isnan(s._a[len(s), 0])  # rows past the end are cleared when thinning


def test_keyed_series_round_trip_and_key_bound() -> None:
    k = KeyedSeries(64, max_keys=2)
    k.add_keyed(0.0, 2, 1.0, 2.0)
    k.add_keyed(0.5, "3", 3.0, 4.0)
    k.add_keyed(1.0, 9, 5.0, 6.0)  # a third key: dropped, counted
    k.add_keyed(1.5, 2, 7.0, 8.0)
    assert list(k.rows()) == [(0.0, 2, 1.0, 2.0), (0.5, "3", 3.0, 4.0), (1.5, 2, 7.0, 8.0)]
    assert k.dropped_keys == 1
    by = k.by_key()
    assert by[2].tolist() == [[0.0, 1.0, 2.0], [1.5, 7.0, 8.0]] and by["3"].tolist() == [[0.5, 3.0, 4.0]]
    assert list(k.rows(1, 2)) == [(0.5, "3", 3.0, 4.0)]


def test_recorder_series_keep_the_run() -> None:
    rec = Recorder(max_samples=16)
    for i in range(100):
        rec.sample(float(i), (1.0, 2.0) if i % 2 else None, {2: (float(i), 0.0)}, i % 3 == 0 if i else None,
                   0.5, 1.0)  # fmt: skip
        rec.plan(i * 1e-3)
    a = rec.samples.array
    assert a[0, 0] == 0.0 and a[-1, 0] >= 100 - rec.samples.stride  # covers the run to its end
    assert math.isnan(a[0, 3])  # no estimate: connected is unknown, not False
    assert rec.recorded_s == 99.0 and rec.connected_est_s == 33.0
    lat = rec.latency_ms()
    assert lat["max"] is not None and 90.0 <= lat["max"] <= 99.0


def test_thinning_allocates_no_temporary() -> None:
    """Thinning in one overlapping assignment made numpy copy half the array each time (RSS steps)."""
    import tracemalloc

    s = Series(20_000, 4)
    for i in range(s.max_samples - 1):
        s.add(i, i, i, i)
    tracemalloc.start()
    try:
        s.add(0, 0, 0, 0)  # fills it: thinned
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert s.stride == 2 and len(s) == 10_000
    assert peak < 10_000  # bytes; the one-go copy of half the array would be 320,000
