"""A ground station for the component tests: its own thread and blocking UDP socket, so it reads every
datagram whatever the service's event loop (the same process) is busy with; signs with ``key`` if given,
and its receiver verifies signatures while keeping unsigned frames (to show there are none)."""

from __future__ import annotations

import socket
import threading

from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import MAVLinkMessage


class ThreadGcs:
    def __init__(self, sysid: int = 255, key: bytes | None = None, port: int = 0) -> None:
        if key is None:
            self.codec, self.rx = MavCodec(sysid, 190), MavCodec(sysid, 0)
        else:
            self.codec = MavCodec(sysid, 190, signing_key=key)
            self.rx = MavCodec(sysid, 0, signing_key=key, allow_unsigned=lambda _mid: True)
        self.received: list[MAVLinkMessage] = []
        self.last_from: tuple[str, int] | None = None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except (TimeoutError, OSError):
                continue
            self.last_from = (str(addr[0]), int(addr[1]))
            self.received.extend(self.rx.decode_datagram(data))

    def send(self, msg: MAVLinkMessage, to: tuple[str, int]) -> None:
        self.sock.sendto(self.codec.encode(msg), to)

    def send_raw(self, data: bytes, to: tuple[str, int]) -> None:
        self.sock.sendto(data, to)

    def of(self, name: str, src: tuple[int, int]) -> list[MAVLinkMessage]:
        return [
            m
            for m in list(self.received)
            if m.get_type() == name and (m.get_srcSystem(), m.get_srcComponent()) == src
        ]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.sock.close()
