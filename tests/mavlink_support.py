"""Shared by the MAVLink tests: hypothesis strategies for message fields, and an async condition poll."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from conftest import until
from hypothesis import strategies as st

from companion.mavlink.base import Address
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import MAVLinkMessage, mavlink

INT_RANGES = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
}


def scalar(ftype: str) -> st.SearchStrategy[Any]:
    """Any value of one MAVLink scalar type (integers over their whole range, floats of their width)."""
    if ftype in INT_RANGES:
        lo, hi = INT_RANGES[ftype]
        return st.integers(lo, hi)
    if ftype == "float":
        return st.floats(width=32)
    if ftype == "double":
        return st.floats(width=64)
    raise AssertionError(f"no strategy for {ftype}")


def fields_of(cls: type[MAVLinkMessage], *, zeros: bool = False) -> st.SearchStrategy[dict[str, Any]]:
    """Arbitrary valid values for every field of ``cls`` (arrays at full length, strings without NUL and
    possibly shorter). ``zeros``: make 0 common, so that MAVLink 2's trimming of trailing zero bytes, which a
    decoder must pad back, is exercised often."""
    array_len = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    parts: dict[str, st.SearchStrategy[Any]] = {}
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = array_len[name]
        if ftype == "char":
            parts[name] = st.binary(min_size=0, max_size=max(n, 1)).map(lambda b: b.replace(b"\x00", b"x"))
            continue
        base = st.one_of(st.just(0), scalar(ftype)) if zeros else scalar(ftype)
        parts[name] = st.lists(base, min_size=n, max_size=n) if n else base
    return st.fixed_dictionaries(parts)


async def wait_for(cond: Callable[[], bool], timeout_s: float = 2.0) -> None:
    """Poll ``cond`` every 5 ms of loop time until true; AssertionError after ``timeout_s``."""
    await until(cond, timeout_s)


# --- endpoint test helpers (a collecting sink, a HEARTBEAT frame) -------------------------------------
Received = list[tuple[bytes, Address]]


def collector() -> tuple[Received, Callable[[bytes, Address], None]]:
    got: Received = []

    def sink(data: bytes, peer: Address) -> None:
        got.append((data, peer))

    return got, sink


def heartbeat(sysid: int = 1) -> bytes:
    return MavCodec(sysid, 1).encode(mavlink.MAVLink_heartbeat_message(2, 3, 81, 4, 4, 3))


def frames_of(n: int, sysid: int = 1) -> list[bytes]:
    codec = MavCodec(sysid, 1)
    return [
        codec.encode(
            mavlink.MAVLink_global_position_int_message(i, 473977420 + i, 85455940, 500, 20, 1, 2, 3, 9)
        )
        for i in range(n)
    ]
