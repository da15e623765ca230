"""MAVLink 2 signing for the companion's own links: the key file, one stream table, a monotone timestamp.

* **Key file** (``--signing-key-file PATH``): 64 hexadecimal characters are the 32-byte key itself; any
  other text is a passphrase whose SHA-256 is the key (as MAVProxy's ``signing setup`` and QGroundControl
  derive it). Surrounding whitespace and a trailing newline are ignored. The key is never logged: logs
  and reports show :attr:`Signing.key_id` (the first 8 hex digits of SHA-256 of the key).
* **One stream table** shared by every receiving codec of every link: the last timestamp accepted per
  (link id, system, component). A frame replayed on another link of the companion carries a timestamp
  that stream already passed, so it is rejected; so is a "new" stream older than a minute.
* **Timestamp**: outgoing frames carry at least the wall clock (10 us since 2015-01-01) and never step
  back; it is persisted to ``PATH.timestamp`` (at most every ``save_every_s`` of wall time and at stop)
  and a restart starts after the stored one, as the signing spec asks.
* **Unsigned allow-list**: as ArduPilot (``accept_list``: RADIO_STATUS, RADIO: a radio modem injects
  them unsigned); everything else unsigned or badly signed is dropped and counted per link.
"""

from __future__ import annotations

import hashlib
import os
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.errors import InputError
from companion.mavlink.codec import MavCodec, key_from_passphrase, signing_timestamp
from companion.mavlink.dialect import mavlink as mav

UNSIGNED_ALLOWED = frozenset({mav.MAVLINK_MSG_ID_RADIO_STATUS, mav.MAVLINK_MSG_ID_RADIO})
_HEX_KEY = re.compile(r"[0-9a-fA-F]{64}")


def key_from_text(text: str) -> bytes:
    """The 32-byte key of a key file's text (64 hex digits, else a passphrase). ValueError if empty."""
    t = text.strip()
    if not t:
        raise ValueError("empty: expected a passphrase or 64 hexadecimal characters")
    return bytes.fromhex(t) if _HEX_KEY.fullmatch(t) else key_from_passphrase(t)


def load_key(path: str | os.PathLike[str]) -> bytes:
    """Read a key file; InputError naming the file (never its content) if it cannot be used."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else type(exc).__name__
        raise InputError(f"{p}: cannot read the signing key file: {reason}") from None
    try:
        return key_from_text(text)
    except ValueError as exc:
        raise InputError(f"{p}: signing key file is {exc}") from None


def key_id(key: bytes) -> str:
    """What logs may show of a key: 8 hex digits of its SHA-256 (not the key, not reversible)."""
    return hashlib.sha256(key).hexdigest()[:8]


class Signing:
    """The signing state of one companion (see the module docstring)."""

    def __init__(
        self,
        key: bytes,
        *,
        timestamp_path: str | os.PathLike[str] | None = None,
        allow_unsigned: frozenset[int] = UNSIGNED_ALLOWED,
        save_every_s: float = 30.0,
        wall: Callable[[], float] = time.time,
    ) -> None:
        if len(key) != 32:
            raise ValueError("a MAVLink 2 signing key is 32 bytes")
        self._key = key
        self.key_id = key_id(key)
        self.allow_unsigned = allow_unsigned
        self.stream_table: dict[tuple[int, int, int], int] = {}
        self.timestamp_path = Path(timestamp_path) if timestamp_path is not None else None
        self._wall = wall
        self._save_every_s = save_every_s
        self._saved_wall = -float("inf")
        self.stored = self._read_stored()
        self.codecs: list[MavCodec] = []  # the sending codecs whose timestamp is persisted

    @classmethod
    def from_key_file(cls, path: str | os.PathLike[str], **kwargs: Any) -> Signing:
        return cls(load_key(path), timestamp_path=f"{os.fspath(path)}.timestamp", **kwargs)

    @property
    def key(self) -> bytes:
        return self._key

    def _read_stored(self) -> int:
        if self.timestamp_path is None:
            return 0
        try:
            return max(0, int(self.timestamp_path.read_text(encoding="ascii").strip()))
        except (OSError, ValueError):
            return 0  # none yet (first run) or unreadable: the wall clock alone

    def start_timestamp(self) -> int:
        """Where a new sending codec starts: after the stored timestamp, never before the wall clock."""
        return max(signing_timestamp(self._wall()), self.stored + 1)

    def receive_options(self) -> dict[str, Any]:
        """``MavCodec`` / ``PeerCodecs`` options of a receiving codec (shared stream table, allow-list)."""
        allowed = self.allow_unsigned
        return {
            "signing_key": self._key,
            "allow_unsigned": lambda mid: mid in allowed,
            "stream_table": self.stream_table,
        }

    def sending_codec(self, system_id: int, component_id: int, link_id: int = 0) -> MavCodec:
        codec = MavCodec(
            system_id,
            component_id,
            signing_key=self._key,
            link_id=link_id,
            timestamp=self.start_timestamp(),
            **{k: v for k, v in self.receive_options().items() if k != "signing_key"},
        )
        self.codecs.append(codec)
        return codec

    def current(self) -> int:
        return max([self.stored, *(c.signing_timestamp for c in self.codecs)])

    def maybe_save(self) -> None:
        """Persist the timestamp if ``save_every_s`` of wall time passed since the last save."""
        if self._wall() - self._saved_wall >= self._save_every_s:
            self.save()

    def save(self) -> None:
        """Write the timestamp (atomically: a crash leaves the old or the new one)."""
        self._saved_wall = self._wall()
        if self.timestamp_path is None:
            return
        ts = self.current()
        tmp = self.timestamp_path.with_name(self.timestamp_path.name + ".tmp")
        try:
            tmp.write_text(f"{ts}\n", encoding="ascii")
            os.replace(tmp, self.timestamp_path)
        except OSError as exc:
            from companion.mavlink.base import log

            log.warning("%s: signing timestamp not saved: %s", self.timestamp_path, exc.strerror or exc)
            return
        self.stored = ts
