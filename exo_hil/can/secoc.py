"""SecOC-style authenticated, fresh master frames, and the session start that binds them.

On the CAN FD profile (``exo.dbc``) every master frame that can move, enable,
configure or time a drive (``Sync``, ``TorqueCommand``, ``ParamRequest``) carries a
64-bit MAC, and ``SessionStart`` carries one under the installation key:

- **Primitive:** HMAC-SHA256 (stdlib ``hmac``), truncated to the first 8 bytes.
  ``tools/bench_can.py`` measures it against AES-CMAC where ``cryptography`` is
  installed; HMAC is used because it needs no dependency and costs about the same
  (see ``docs/safety.md``).
- **Session key:** ``Ks = HMAC(K, "exo-hil session key v1\\0" || S)``, with ``K`` the
  per-installation key (:mod:`exo_hil.keys`) and ``S`` the master's random 64-bit
  session nonce.
- **Frame MAC:** ``HMAC(Ks, id (2 bytes, big-endian) || F (4 bytes, big-endian) ||
  payload bytes between the CRC and the MAC)[:8]``. ``F`` is the frame id's 32-bit
  freshness counter; its low 8 bits are the frame's E2E ``Counter``, so only the MAC
  adds bytes. The receiver rebuilds ``F`` as the smallest value above the last one
  it accepted with those low bits, accepts it only up to ``window`` (64) ahead and
  only when the MAC verifies; then ``F`` is the new reference. ``F`` is strictly
  monotonic per id within a session, so a repeated, replayed or reordered frame
  fails, and frames of an old session fail the MAC (another ``S``).
- **Session start:** the master sends ``SessionRequest``; each drive answers a
  ``SessionResponse`` with a fresh random 64-bit challenge ``C`` (single use); the
  master answers ``SessionStart_N`` with ``S`` and the protocol digest, MAC'd as
  ``HMAC(K, "exo-hil session start v1\\0" || id || C || payload)[:8]``. A replayed
  start meets another (or no) challenge and is refused; the drive answers its
  outcome in a ``SessionResponse``.

The E2E CRC stays the outer layer: the MAC bytes are written first, then the CRC is
computed over the frame as usual (:meth:`Codec.reseal`). The e-stop is never
authenticated: stopping must never need a key.

Classic CAN (``exo_classic.dbc``) has no room for a MAC in its 7- and 8-byte frames
at the rates it must carry: it runs the same session start (so a new master is
accepted, and a stale counter within a session is still rejected) without
authentication, and needs an isolated bus (``docs/safety.md``).
"""

from __future__ import annotations

import hmac
import secrets
import struct
from collections.abc import Callable, Sequence
from typing import Protocol, cast

import can

from exo_hil.can.codec import Codec
from exo_hil.can.e2e import crc16_ccitt_false
from exo_hil.can.errors import FreshnessError, MacError, NoSessionError
from exo_hil.can.messages import Param

__all__ = [
    "DIGEST_PARAMS",
    "NONCE_BYTES",
    "Authenticator",
    "Sealer",
    "Verifier",
    "frame_mac",
    "keyed_hmac",
    "settings_digest",
    "start_mac",
]

NONCE_BYTES = 8
_SESSION_LABEL = b"exo-hil session key v1\0"
_START_LABEL = b"exo-hil session start v1\0"
_HEAD = struct.Struct(">HI")
_F32 = struct.Struct("<f")
_FRESHNESS_MAX = (1 << 32) - 1

#: the settings covered by the settings digest, in order (the master's read-back)
DIGEST_PARAMS = (
    Param.TORQUE_LIMIT_NM,
    Param.RATE_LIMIT_NM_S,
    Param.WATCHDOG_TIMEOUT_S,
    Param.ENCODER_CPR,
    Param.POSITION_MIN_RAD,
    Param.POSITION_MAX_RAD,
    Param.VELOCITY_LIMIT_RAD_S,
    Param.STOP_MODE,
    Param.HEARTBEAT_PERIOD_S,
    Param.DEFECTS,
)


def settings_digest(values: Sequence[float]) -> int:
    """CRC-16/CCITT-FALSE over the float32 (little-endian) of ``values``, in order.

    The drive carries it in every status (FD) or heartbeat (classic); the master
    computes it from the values it read back (the parameters of
    ``exo_hil.runtime.session.READBACK``), so any change of a setting after the
    read-back shows in the next frame.
    """
    data = b"".join(_F32.pack(float(v)) for v in values)
    return crc16_ccitt_false(data)


def session_key(key: bytes, session_nonce: int) -> bytes:
    """``Ks = HMAC-SHA256(K, label || S)``: the key of one session's frame MACs."""
    return hmac.digest(key, _SESSION_LABEL + session_nonce.to_bytes(NONCE_BYTES, "big"), "sha256")


def start_mac(key: bytes, frame_id: int, challenge: int, body: bytes | bytearray) -> bytes:
    """The 8-byte MAC of a SessionStart: under ``K`` over id, the drive's challenge and
    the payload between CRC and MAC."""
    msg = (
        _START_LABEL
        + frame_id.to_bytes(2, "big")
        + challenge.to_bytes(NONCE_BYTES, "big")
        + bytes(body)
    )
    return hmac.digest(key, msg, "sha256")[:8]


def frame_mac(ks: bytes, frame_id: int, freshness: int, body: bytes | bytearray, n: int) -> bytes:
    """The ``n``-byte MAC of a frame: ``HMAC-SHA256(Ks, id || F || body)[:n]``, the
    definition that :class:`Authenticator` computes from a keyed copy."""
    return hmac.digest(ks, _HEAD.pack(frame_id, freshness) + bytes(body), "sha256")[:n]


class Keyed(Protocol):
    """What an HMAC keyed once is to :class:`Authenticator`: copied, then fed."""

    def copy(self) -> Keyed: ...
    def update(self, data: bytes, /) -> None: ...
    def digest(self) -> bytes: ...


def keyed_hmac(ks: bytes) -> Keyed:
    """An HMAC-SHA256 keyed with ``ks``, to be copied once a MAC.

    Where OpenSSL backs :mod:`hmac` (CPython's builds), its C object itself: copying
    it and one update cost 1.1 µs a MAC against 2.2 µs for a one-shot
    :func:`hmac.digest` (which hashes the key's padded blocks anew each time) and
    1.5 µs for a copy of the Python wrapper (``tools/bench_can.py``).
    """
    keyed = hmac.new(ks, digestmod="sha256")
    inner = getattr(keyed, "_hmac", None)  # CPython's OpenSSL HMAC object (None without)
    return cast(Keyed, inner if inner is not None else keyed)


class Authenticator:
    """What both ends share: the installation key, the codec and its MAC layouts."""

    def __init__(self, codec: Codec, key: bytes | None) -> None:
        if key is not None and len(key) < 16:
            raise ValueError(f"key: expected at least 16 bytes, got {len(key)}")
        self.codec = codec
        self.key = key or b""
        #: MACs are written and checked (a key, and a profile with MAC signals); else
        #: only the session start and the freshness are kept (classic CAN, or an
        #: unauthenticated model in unit tests)
        self.enabled = key is not None and bool(codec.authenticated_ids)
        self._spans: dict[int, tuple[int, int, int]] = {
            fid: codec.mac_span(fid) for fid in codec.authenticated_ids
        }
        self._crc = {fid: codec.crc_function(fid) for fid in self._spans}
        #: an HMAC keyed with the session key the frame MACs are under, which each MAC
        #: copies (none yet: a zero key, which no drive's session has)
        self._keyed = keyed_hmac(b"\0" * 32)
        self.session_nonce: int | None = None

    def _use_session_key(self, ks: bytes) -> None:
        self._keyed = keyed_hmac(ks)

    def _mac(self, frame_id: int, freshness: int, data: bytes | bytearray) -> bytes:
        """``HMAC-SHA256(Ks, id || F || payload)[:n]`` (:func:`frame_mac`, bit for bit)."""
        k, off, n = self._spans[frame_id]
        h = self._keyed.copy()  # the key's two padded blocks are hashed once a session
        h.update(_HEAD.pack(frame_id, freshness) + data[k:off])
        return h.digest()[:n]

    def start_mac_of(self, frame: can.Message, challenge: int) -> bytes:
        """The MAC ``frame`` (a SessionStart) must carry for ``challenge``."""
        k, off, _n = self._spans[frame.arbitration_id]
        return start_mac(self.key, frame.arbitration_id, challenge, frame.data[k:off])


class Sealer(Authenticator):
    """The master's side: per-id freshness counters, MACs written into frames."""

    def __init__(
        self,
        codec: Codec,
        key: bytes | None,
        *,
        nonce_source: Callable[[int], bytes] = secrets.token_bytes,
    ) -> None:
        super().__init__(codec, key)
        self._nonce = nonce_source
        self._fresh: dict[object, int] = {}

    def new_session(self) -> int:
        """Draw a fresh session nonce ``S``; the freshness counters restart."""
        nonce = int.from_bytes(self._nonce(NONCE_BYTES), "big")
        self.session_nonce = nonce
        self._use_session_key(session_key(self.key, nonce))
        self._fresh.clear()
        return nonce

    def next_freshness(self, stream: object) -> int:
        """The freshness value of the next frame of ``stream`` (a frame id, or a group
        of ids always sent together); its low bits are the frames' E2E counter."""
        value = self._fresh.get(stream, 0)
        if value > _FRESHNESS_MAX:
            raise NoSessionError("freshness counter exhausted: start a new session")
        self._fresh[stream] = value + 1
        return value

    def seal(self, frame: can.Message, freshness: int) -> None:
        """Write the MAC of ``frame`` for ``freshness`` and recompute its CRC (in place)."""
        if not self.enabled or frame.arbitration_id not in self._spans:
            return
        fid = frame.arbitration_id
        k, off, n = self._spans[fid]
        data = frame.data
        data[off : off + n] = self._mac(fid, freshness, data)
        data[:k] = self._crc[fid](data[k:]).to_bytes(k, "little")

    def seal_start(self, frame: can.Message, challenge: int) -> None:
        """Write the MAC of a SessionStart for the drive's ``challenge``, then the CRC."""
        if not self.enabled or frame.arbitration_id not in self._spans:
            return  # classic CAN: not authenticated
        _k, off, n = self._spans[frame.arbitration_id]
        frame.data[off : off + n] = self.start_mac_of(frame, challenge)
        self.codec.reseal(frame)


class Verifier(Authenticator):
    """The drives' side: challenges, the current session, and per-id freshness.

    Parameters
    ----------
    codec, key
        The shared codec and the installation key.
    window
        Largest accepted advance of the freshness value (default: a quarter of the
        E2E counter's modulus, 64 on CAN FD).
    nonce_source
        Random bytes for the challenges (``secrets.token_bytes``).
    """

    def __init__(
        self,
        codec: Codec,
        key: bytes | None,
        *,
        window: int | None = None,
        nonce_source: Callable[[int], bytes] = secrets.token_bytes,
    ) -> None:
        super().__init__(codec, key)
        self._modulus = codec.counter_modulus
        self.window = window if window is not None else self._modulus // 4
        self._nonce = nonce_source
        self._challenges: dict[int, int] = {}
        self._last: dict[int, int] = {}
        self.members: set[int] = set()

    def challenge(self, node: int) -> int:
        """``node``'s outstanding challenge, or a fresh one: a master repeating its
        request (drives slow to start) gets the same one, so its start cannot cross a
        newer challenge. Single use: any SessionStart consumes it."""
        value = self._challenges.get(node)
        if value is None:
            value = self._challenges[node] = int.from_bytes(self._nonce(NONCE_BYTES), "big")
        return value

    def take_challenge(self, node: int) -> int | None:
        """``node``'s outstanding challenge, consumed (None if there is none)."""
        return self._challenges.pop(node, None)

    def start_ok(self, frame: can.Message, challenge: int) -> bool:
        """Whether the SessionStart ``frame`` carries the MAC for ``challenge``."""
        if not self.enabled:
            return True
        _k, off, n = self._spans[frame.arbitration_id]
        return hmac.compare_digest(
            bytes(frame.data[off : off + n]), self.start_mac_of(frame, challenge)
        )

    def join(self, node: int, session_nonce: int) -> bool:
        """``node`` joins session ``S``; returns True when that starts a new session
        (freshness restarts, the previous session's members leave)."""
        # a member starting again is a new master (classic CAN has no nonce to tell)
        new = session_nonce != self.session_nonce or not self.members or node in self.members
        if new:
            self.session_nonce = session_nonce
            self._use_session_key(session_key(self.key, session_nonce))
            self._last.clear()
            self.members = set()
        self.members.add(node)
        return new

    def verify(self, frame: can.Message, counter: int) -> int:
        """Check an authenticated ``frame`` whose E2E counter is ``counter``.

        Returns its freshness value; raises :class:`NoSessionError` (no session),
        :class:`FreshnessError` (not within ``window`` beyond the last accepted one)
        or :class:`MacError`. A rejected frame changes nothing.
        """
        fid = frame.arbitration_id
        if self.session_nonce is None or not self.members:
            raise NoSessionError(
                f"Authenticated frame 0x{fid:03X} outside a session: expected a SessionStart first."
            )
        last = self._last.get(fid, -1)
        nxt = last + 1
        fresh = nxt + (counter - nxt) % self._modulus
        if fresh - last > self.window:
            raise FreshnessError(
                f"Freshness of frame 0x{fid:03X}: expected a counter {nxt % self._modulus}.."
                f"{(last + self.window) % self._modulus} (mod {self._modulus}) after "
                f"{last}, got {counter} (a repeated, replayed or old frame)."
            )
        if not self.enabled:
            self._last[fid] = fresh
            return fresh
        _k, off, n = self._spans[fid]
        data = frame.data
        if not hmac.compare_digest(data[off : off + n], self._mac(fid, fresh, data)):
            raise MacError(
                f"MAC of frame 0x{fid:03X} (freshness {fresh}) does not verify under the "
                "session key."
            )
        self._last[fid] = fresh
        return fresh
