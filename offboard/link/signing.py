"""MAVLink 2 message signing: keys, signing outgoing frames, verifying incoming ones.

The signature (MAVLink 2 spec, "Message Signing") is 13 bytes appended to a frame whose header
has incompat flag 0x01: link id (1 byte), timestamp (6 bytes, little endian, units of 10 us since
2015-01-01 00:00 UTC), and the first 6 bytes of sha256(secret_key + header + payload + crc +
link id + timestamp).

Keys (`load_key`): a key file holds either the 32-byte key raw, or as 64 hex digits, or a
passphrase (one line of text), which becomes sha256(passphrase) exactly as pymavlink / MAVProxy's
``signing setup PASSPHRASE`` do. The file must not be readable or writable by group or others
(mode 0600 or stricter); the key is never printed or logged (`SigningKey`'s repr hides it).

`Verifier` is the receive side: it accepts a frame only if it is signed with the key and its
timestamp is newer than the last accepted one of the same (link id, system, component) stream,
and counts every rejection by kind (``unsigned``, ``bad signature``, ``replayed``). Unlike
pymavlink's own check, a stream's timestamp only advances after the signature is verified, so a
forged frame with a future timestamp cannot lock out the genuine sender.

`secure_transport(...)` is `offboard.link.transport.MavlinkTransport` locked to the autopilot's
address once it is found, with signing required on UDP links when a key is given: outgoing
frames signed (pymavlink), incoming frames verified here before parsing.
"""

from __future__ import annotations

import hashlib
import os
import stat
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from offboard.errors import ConfigError
from offboard.link.address import ConnectionSpec
from offboard.link.messages import MAVLinkMessage
from offboard.link.transport import MavlinkTransport

#: 2015-01-01 00:00:00 UTC in Unix seconds (the MAVLink signing epoch)
SIGNING_EPOCH_UNIX_S = 1420070400
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13


@dataclass(frozen=True, slots=True)
class SigningKey:
    """A 32-byte secret key; `repr` never shows it."""

    secret: bytes = field(repr=False)
    source: str = ""

    def __post_init__(self) -> None:
        if len(self.secret) != 32:
            raise ConfigError("--signing-key", f"a signing key is 32 bytes, got {len(self.secret)}")

    def __repr__(self) -> str:
        return f"SigningKey(<hidden>, source={self.source!r})"


def key_from_passphrase(passphrase: str) -> SigningKey:
    """sha256 of the passphrase (UTF-8), as pymavlink / MAVProxy derive it."""
    if not passphrase:
        raise ConfigError(
            "--signing-key", "the passphrase is empty", "put a passphrase or a 32-byte key in the file"
        )
    return SigningKey(hashlib.sha256(passphrase.encode("utf-8")).digest(), "passphrase")


def load_key(path: str | Path, check_mode: bool = True) -> SigningKey:
    """The key in file `path` (raw 32 bytes, 64 hex digits, or a passphrase line). The file must
    be private to its owner (no group/other permission bits) unless `check_mode` is False."""
    p = Path(path)
    try:
        st = p.stat()
        data = p.read_bytes()
    except OSError as exc:
        raise ConfigError(
            "--signing-key", f"cannot read {p}: {exc.strerror}", "give a file holding the key or a passphrase"
        ) from None
    if check_mode and os.name == "posix" and st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(
            "--signing-key",
            f"{p} is accessible by group or others (mode {stat.S_IMODE(st.st_mode):04o})",
            f"chmod 600 {p}",
        )
    text = data.strip()
    if len(text) == 64 and all(c in b"0123456789abcdefABCDEF" for c in text):
        return SigningKey(bytes.fromhex(text.decode()), str(p))
    if len(data) == 32 and any(b < 32 or b > 126 for b in data):
        return SigningKey(bytes(data), str(p))  # a raw binary key
    k = key_from_passphrase(text.decode("utf-8", "replace"))
    return SigningKey(k.secret, str(p))


def write_key_file(path: str | Path, key: SigningKey | None = None) -> SigningKey:
    """Write `key` (default: 32 random bytes) as hex to `path` with mode 0600."""
    key = key or SigningKey(os.urandom(32), str(path))
    fd = os.open(str(path), os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, key.secret.hex().encode() + b"\n")
    finally:
        os.close(fd)
    return key


def signing_timestamp(unix_s: float) -> int:
    """MAVLink signing timestamp (10 us units since 2015-01-01) of a Unix time."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000))


class Signer:
    """Appends signatures to frames of one link. `clock` gives Unix seconds (injected)."""

    def __init__(self, key: SigningKey, link_id: int = 0, clock: Callable[[], float] = time.time) -> None:
        self._key = key.secret
        self.link_id = link_id & 0xFF
        self._clock = clock
        self._ts = 0

    def next_timestamp(self) -> int:
        self._ts = max(self._ts + 1, signing_timestamp(self._clock()))
        return self._ts

    def sign(self, frame: bytes) -> bytes:
        """`frame` = header (with the signed flag set) + payload + crc; returns it signed."""
        tail = struct.pack("<BQ", self.link_id, self.next_timestamp())[:7]
        sig = hashlib.sha256(self._key + frame + tail).digest()[:6]
        return frame + tail + sig


def frame_length(data: bytes, i: int = 0) -> int | None:
    """Length of the MAVLink frame starting at data[i] (v1 or v2), None if not a whole frame."""
    n = len(data)
    if i >= n:
        return None
    if data[i] == 0xFD and i + 10 <= n:
        flen = 12 + data[i + 1] + (SIGNATURE_LEN if data[i + 2] & IFLAG_SIGNED else 0)
    elif data[i] == 0xFE and i + 6 <= n:
        flen = 8 + data[i + 1]
    else:
        return None
    return flen if i + flen <= n else None


class Verifier:
    """Receive-side signing check. `filter(datagram)` returns the datagram with every frame that
    fails removed; `counters` says why frames were dropped."""

    def __init__(self, key: SigningKey) -> None:
        self._key = key.secret
        self._last: dict[tuple[int, int, int], int] = {}
        self.accepted = 0
        self.counters: dict[str, int] = {}

    def _count(self, what: str) -> None:
        self.counters[what] = self.counters.get(what, 0) + 1

    @property
    def rejected(self) -> int:
        return sum(self.counters.values())

    def check(self, frame: bytes) -> str | None:
        """None if `frame` (one whole frame) is accepted, else why not."""
        if frame[0] != 0xFD or not frame[2] & IFLAG_SIGNED or len(frame) < 12 + SIGNATURE_LEN:
            return "unsigned"
        body, tail = frame[:-6], frame[-6:]
        if hashlib.sha256(self._key + body).digest()[:6] != tail:
            return "bad signature"
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, frame[5], frame[6])
        last = self._last.get(stream)
        if last is not None and ts <= last:
            return "replayed"
        self._last[stream] = ts
        return None

    def filter(self, data: bytes) -> bytes:
        out = []
        i = 0
        n = len(data)
        while i < n:
            flen = frame_length(data, i)
            if flen is None:
                self._count("unframed bytes")
                break
            frame = data[i : i + flen]
            why = self.check(frame)
            if why is None:
                self.accepted += 1
                out.append(frame)
            else:
                self._count(why)
            i += flen
        return b"".join(out)


class SecureTransport(MavlinkTransport):
    """`MavlinkTransport` that (1) once `set_target(sysid)` has been called (the daemon does
    so at the autopilot's first HEARTBEAT) accepts datagrams only from the address that
    system was first heard from, dropping and counting all others per source address
    (`foreign_datagrams`, `foreign_sources`), and (2) with a key, signs everything it sends
    and drops every incoming frame that is unsigned, wrongly signed or replayed (counted in
    `verifier.counters`)."""

    def __init__(
        self, spec: ConnectionSpec, key: SigningKey | None = None, link_id: int = 0, **kw: Any
    ) -> None:
        super().__init__(spec, **kw)
        self.verifier: Verifier | None = None
        self.foreign_datagrams = 0
        self.foreign_sources: dict[str, int] = {}
        self._locked_addr: object = None
        if key is not None:
            if not self._datagrams:
                self.close()
                raise ConfigError(
                    "--signing-key",
                    f"signing is supported on UDP links only, not {spec.kind}",
                    "use udpin:// or udpout://",
                )
            s = self.mav.signing
            s.secret_key = key.secret
            s.link_id = link_id & 0xFF
            s.sign_outgoing = True
            s.timestamp = signing_timestamp(time.time())
            self.verifier = Verifier(key)

    @property
    def locked_address(self) -> object:
        return self._locked_addr

    def _parse_datagram(
        self, data: bytes, addr: object, t_recv: float, out: list[tuple[MAVLinkMessage, float]]
    ) -> None:
        # signature first, so an unsigned frame can never latch an address
        if self.verifier is not None:
            data = self.verifier.filter(data)
            if not data:
                return
        if self._locked_addr is None and self._target is not None:
            self._locked_addr = self._addr_by_system.get(self._target)
        if self._locked_addr is not None and addr != self._locked_addr:
            self.foreign_datagrams += 1
            key = f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) else str(addr)
            self.foreign_sources[key] = self.foreign_sources.get(key, 0) + 1
            return
        super()._parse_datagram(data, addr, t_recv, out)


def secure_transport(
    spec: ConnectionSpec, key: SigningKey | None = None, link_id: int = 0, **kw: Any
) -> SecureTransport:
    """A `SecureTransport` (source lock, optional signing)."""
    return SecureTransport(spec, key, link_id, **kw)
