"""MAVLink 2 signing (offboard.link.signing, offboard.link.framing.Framer): checked against pymavlink's own
signing implementation (an independent one) in both directions, plus the rejection kinds and the
key file rules."""

from __future__ import annotations

import hashlib
import os
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink

from offboard.errors import ConfigError
from offboard.link.address import parse_connection
from offboard.link.framing import Framer
from offboard.link.signing import (
    Signer,
    SigningKey,
    Verifier,
    key_from_passphrase,
    load_key,
    secure_transport,
    signing_timestamp,
    write_key_file,
)

KEY = key_from_passphrase("correct horse")
T0 = 1.7e9  # a Unix time


def _lpn(framer: Framer, t_ms: int = 1000) -> bytes:
    return framer.pack("LOCAL_POSITION_NED", t_ms, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0)


def test_passphrase_key_is_sha256_as_pymavlink():
    """Passphrase -> key is sha256(passphrase) (what MAVProxy's `signing setup` does)."""
    assert KEY.secret == hashlib.sha256(b"correct horse").digest()
    assert "hidden" in repr(KEY) and KEY.secret.hex() not in repr(KEY)


def test_our_signed_frame_is_accepted_by_pymavlink():
    """A frame signed by the SITL's Framer + Signer passes pymavlink's signature check."""
    frame = _lpn(Framer(1, 1, Signer(KEY, link_id=3, clock=lambda: T0)))
    rx = mavlink.MAVLink(None)
    rx.signing.secret_key = KEY.secret
    msg = rx.decode(bytearray(frame))
    assert msg.get_type() == "LOCAL_POSITION_NED" and msg.x == 1.0
    assert rx.signing.goodsig_count == 1
    assert frame[-13] == 3 and int.from_bytes(frame[-12:-6], "little") == signing_timestamp(T0)


def test_pymavlink_signed_frame_is_accepted_by_our_verifier():
    """A frame signed by pymavlink passes `Verifier`; the same bytes again are a replay."""
    tx = mavlink.MAVLink(None, srcSystem=254, srcComponent=191)
    tx.signing.secret_key = KEY.secret
    tx.signing.sign_outgoing = True
    tx.signing.timestamp = signing_timestamp(T0)
    frame = bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(tx))
    v = Verifier(KEY)
    assert v.check(frame) is None
    assert v.check(frame) == "replayed"


def test_unsigned_and_wrong_key_are_rejected_and_counted():
    """`filter` keeps good frames of a datagram and counts unsigned and wrongly signed ones."""
    good = _lpn(Framer(1, 1, Signer(KEY, clock=lambda: T0)))
    unsigned = _lpn(Framer(1, 1))
    wrong = _lpn(Framer(1, 1, Signer(SigningKey(bytes(32)), clock=lambda: T0)))
    v = Verifier(KEY)
    assert v.filter(unsigned + good + wrong) == good
    assert v.counters == {"unsigned": 1, "bad signature": 1}


def test_forged_future_timestamp_does_not_lock_out_the_sender():
    """A wrongly signed frame with a far-future timestamp must not advance the stream's clock
    (pymavlink's own check does advance it before verifying)."""
    future = _lpn(Framer(1, 1, Signer(SigningKey(bytes(32)), clock=lambda: T0 + 1e6)))
    genuine = _lpn(Framer(1, 1, Signer(KEY, clock=lambda: T0)))
    v = Verifier(KEY)
    assert v.check(future) == "bad signature"
    assert v.check(genuine) is None


def test_key_file_must_be_private(tmp_path):
    """A key file readable by others is refused with the chmod fix; mode 0600 is accepted."""
    p = tmp_path / "key"
    write_key_file(p, KEY)
    assert (os.stat(p).st_mode & 0o777) == 0o600
    assert load_key(p).secret == KEY.secret
    os.chmod(p, 0o644)
    with pytest.raises(ConfigError) as e:
        load_key(p)
    assert e.value.problem == f"{p} is accessible by group or others (mode 0644)"
    assert e.value.fix == f"chmod 600 {p}"


def test_key_file_with_a_passphrase(tmp_path):
    """A key file holding a passphrase line gives sha256(passphrase)."""
    p = tmp_path / "pass"
    p.write_text("correct horse\n")
    os.chmod(p, 0o600)
    assert load_key(p).secret == KEY.secret


def test_secure_transport_signs_and_verifies_against_pymavlink():
    """SecureTransport with a key: what it sends verifies in pymavlink; an unsigned datagram
    sent to it yields nothing and is counted; a signed one yields the message."""
    link = secure_transport(parse_connection("udpin://127.0.0.1:0"), KEY)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(2.0)
    try:
        peer.sendto(_lpn(Framer(1, 1)), link.local_address)
        assert link.poll(0.5) == []
        assert link.verifier.counters == {"unsigned": 1}
        peer.sendto(_lpn(Framer(1, 1, Signer(KEY))), link.local_address)
        ((msg, _),) = link.poll(1.0)
        assert msg.get_type() == "LOCAL_POSITION_NED"
        link.set_target(1)
        link.send(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
        data = peer.recv(1000)
        rx = mavlink.MAVLink(None)
        rx.signing.secret_key = KEY.secret
        assert rx.decode(bytearray(data)).get_type() == "HEARTBEAT" and rx.signing.goodsig_count == 1
    finally:
        link.close()
        peer.close()


def test_source_lock_drops_and_counts_other_addresses():
    """After set_target(1), a datagram claiming system 1 from another address is dropped and
    counted per source; the autopilot's own address still gets through."""
    link = secure_transport(parse_connection("udpin://127.0.0.1:0"))
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap.bind(("127.0.0.1", 0))
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoof.bind(("127.0.0.1", 0))
    try:
        ap.sendto(_lpn(Framer(1, 1), 1000), link.local_address)
        assert len(link.poll(1.0)) == 1
        link.set_target(1)
        spoof.sendto(_lpn(Framer(1, 1), 2000), link.local_address)
        assert link.poll(0.3) == []
        assert link.foreign_sources == {f"127.0.0.1:{spoof.getsockname()[1]}": 1}
        ap.sendto(_lpn(Framer(1, 1), 3000), link.local_address)
        ((msg, _),) = link.poll(1.0)
        assert msg.time_boot_ms == 3000
    finally:
        link.close()
        ap.close()
        spoof.close()
