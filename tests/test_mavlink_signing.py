"""companion.mavlink.signing: key files, one stream table across links, a timestamp that never goes back."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from companion.errors import InputError
from companion.mavlink.codec import MavCodec, signing_timestamp
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.signing import Signing, key_from_text, load_key

KEY = key_from_text("a passphrase")


def test_key_file_passphrase_or_hex(tmp_path: Path) -> None:
    f = tmp_path / "k"
    f.write_text("  a passphrase \n")
    assert load_key(f) == hashlib.sha256(b"a passphrase").digest() == KEY
    f.write_text("ab" * 32 + "\n")
    assert load_key(f) == bytes.fromhex("ab" * 32)
    f.write_text("\n")
    with pytest.raises(InputError, match="empty") as exc:
        load_key(f)
    assert str(f) in str(exc.value)
    with pytest.raises(InputError, match="cannot read"):
        load_key(tmp_path / "missing")


def _frame(sender: MavCodec, seq: int = 1) -> bytes:
    return sender.encode(mav.MAVLink_ping_message(1, seq, 0, 0))


def test_one_stream_table_rejects_a_frame_replayed_on_another_link() -> None:
    s = Signing(KEY)
    link_a, link_b = MavCodec(1, 191, **s.receive_options()), MavCodec(1, 191, **s.receive_options())
    frame = _frame(MavCodec(255, 190, signing_key=KEY))
    assert len(link_a.decode_datagram(frame)) == 1
    assert link_b.decode_datagram(frame) == []  # the same frame on another link: a replay
    assert link_a.decode_datagram(frame) == []  # and on the same link
    assert link_b.stats.bad_signature == 1 and link_a.stats.bad_signature == 1


def test_unsigned_wrong_key_and_old_timestamps_are_dropped_radio_status_allowed() -> None:
    s = Signing(KEY)
    rx = MavCodec(1, 191, **s.receive_options())
    assert rx.decode_datagram(_frame(MavCodec(255, 190))) == []
    assert rx.decode_datagram(_frame(MavCodec(255, 190, signing_key=key_from_text("other")))) == []
    old = MavCodec(250, 190, signing_key=KEY, timestamp=0)
    old._mav.signing.timestamp = signing_timestamp() - 100 * 3600 * 100_000  # 100 h ago: a stale stream
    old._before_pack = lambda: None  # type: ignore[method-assign]  # keep the past timestamp
    assert rx.decode_datagram(_frame(old)) == []
    radio = MavCodec(3, 68).encode(mav.MAVLink_radio_status_message(200, 190, 90, 10, 20, 0, 0))
    assert [m.get_type() for m in rx.decode_datagram(radio)] == ["RADIO_STATUS"]
    counts = rx.signing_counts()
    assert counts["rejected"] == 3 and counts["bad"] == 2 and counts["allowed_unsigned"] == 1


def test_timestamp_persists_and_never_goes_back(tmp_path: Path) -> None:
    path = tmp_path / "k.timestamp"
    future = signing_timestamp() + 10**9  # a clock that ran ahead (or a previous run's last frame)
    path.write_text(f"{future}\n")
    s = Signing(KEY, timestamp_path=path)
    tx = s.sending_codec(1, 191)
    first = MavCodec(255, 0, signing_key=KEY, allow_unsigned=lambda _m: True)
    msgs = first.decode_datagram(_frame(tx))
    assert msgs and tx.signing_timestamp > future
    s.save()
    stored = int(path.read_text())
    assert stored >= tx.signing_timestamp
    again = Signing(KEY, timestamp_path=path).sending_codec(1, 191)
    assert again.signing_timestamp > stored  # a restart starts after what was stored
    path.write_text("garbage")
    before = signing_timestamp()
    assert Signing(KEY, timestamp_path=path).start_timestamp() >= before  # unreadable: the wall clock
