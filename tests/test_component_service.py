"""The component's wiring in the service, without sockets: GCS admission (signing, allow-list), the
start-up warning for an open GCS link, the parameter file, and the bad files that must stop start-up."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest
from service_support import options

from companion.errors import InputError
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.service.service import Service


class _Endpoint:
    """Collects what the component sends back."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def send(self, data: bytes, peer: object = None) -> bool:
        self.sent.append(data)
        return True


def _msg(msg: MAVLinkMessage, sysid: int = 255, key: bytes | None = None) -> MAVLinkMessage:
    tx = MavCodec(sysid, 190) if key is None else MavCodec(sysid, 190, signing_key=key)
    rx = MavCodec(1, 191) if key is None else MavCodec(1, 191, signing_key=key)
    (out,) = rx.decode(tx.encode(msg))
    return out


def test_gcs_allow_list_and_unsigned_frames_on_a_signed_service(tmp_path: Path) -> None:
    svc = Service(options("ci", "--gcs-sysid", "255,200"))
    hb = mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    assert svc.component.admit(_msg(hb, 255), "gcs") == ""
    assert svc.component.admit(_msg(hb, 254), "gcs") == "sysid_not_allowed"
    assert svc.component.admit(_msg(hb, 254), "attach") == ""  # an internal bridge is not a GCS
    key_file = tmp_path / "k"
    key_file.write_text("pass")
    signed = Service(options("ci", "--signing-key-file", str(key_file)))
    assert signed.signing is not None
    radio = _msg(mav.MAVLink_radio_status_message(1, 2, 3, 4, 5, 0, 0), 3)
    assert signed.component.admit(radio, "gcs") == "unsigned"  # heard, never forwarded
    good = _msg(hb, 255, signed.signing.key)
    assert good.get_signed() and signed.component.admit(good, "gcs") == ""


def test_open_gcs_link_without_a_key_warns(caplog: pytest.LogCaptureFixture) -> None:
    svc = Service(options("ci"))
    with caplog.at_level(logging.WARNING, logger="companion.service"):
        svc.component.warn_insecure(["udpout:127.0.0.1:14550", "udpin:0.0.0.0:14551"])
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and "udpin:0.0.0.0:14551" in lines[0] and "--signing-key-file" in lines[0]


def test_bad_key_files_and_an_existing_tlog_stop_the_start(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="cannot read the signing key file"):
        Service(options("ci", "--signing-key-file", str(tmp_path / "missing")))
    empty = tmp_path / "empty"
    empty.write_text("  \n")
    with pytest.raises(InputError, match="empty"):
        Service(options("ci", "--signing-key-file", str(empty)))
    tlog = tmp_path / "old.tlog"
    tlog.write_bytes(b"x" * 100)
    with pytest.raises(InputError, match="--force"):
        Service(options("ci", "--tlog", str(tlog)))
    assert tlog.read_bytes() == b"x" * 100
    svc = Service(options("ci", "--tlog", str(tlog), "--force"))
    assert svc.tlog is not None
    svc.tlog.close()


def test_parameters_persist_in_the_profiles_param_file(tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    svc = Service(options("ci", f"--set=service.param_file={path}"))
    ep = _Endpoint()
    svc.links.kind_of = lambda _ep: "gcs"  # type: ignore[method-assign,assignment]  # as if a --gcs link
    pset = mav.MAVLink_param_set_message(1, 191, b"RLY_RANGE_M", 42_000.0, mav.MAV_PARAM_TYPE_REAL32)
    assert svc.component.receive(_msg(pset), ep, ("127.0.0.1", 1))  # type: ignore[arg-type]
    assert ep.sent  # the PARAM_VALUE echo
    assert json.loads(path.read_text())["RLY_RANGE_M"] == 42_000.0
    again = Service(options("ci", f"--set=service.param_file={path}"))
    assert again.component.table.get("RLY_RANGE_M") == 42_000.0
    assert again.mission._pending["range_m"] == 42_000.0  # applied at the first plan
    path.write_text('{"RLY_RANGE_M": -5}')
    with pytest.raises(InputError, match="out of range"):
        Service(options("ci", f"--set=service.param_file={path}"))
    path.write_text("not json")
    with pytest.raises(InputError, match="cannot read the parameter file"):
        Service(options("ci", f"--set=service.param_file={path}"))
