"""SecOC-style MACs, freshness and keys (exo_hil.can.secoc, exo_hil.keys, keygen)."""

from __future__ import annotations

import hmac
import os
import stat
from pathlib import Path

import can
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_hil.can import errors as E
from exo_hil.can import secoc
from exo_hil.can.codec import Codec
from exo_hil.can.messages import ControlWord, Sync, TorqueCommand, TorqueSetpoint
from exo_hil.can.secoc import Sealer, Verifier, frame_mac, session_key, settings_digest
from exo_hil.cli.main import cli
from exo_hil.keys import KEY_ENV, KeyFileError, default_key_path, generate_key, load_key

FD = Codec.load("exo.dbc")
CLASSIC = Codec.load("exo_classic.dbc")
KEY = bytes(range(32))
CMD = FD.frame_id(TorqueCommand, 1)


def _pair(nonce: int = 0x0102030405060708) -> tuple[Sealer, Verifier]:
    sealer = Sealer(FD, KEY, nonce_source=lambda n: nonce.to_bytes(n, "big"))
    verifier = Verifier(FD, KEY)
    s = sealer.new_session()
    verifier.join(1, s)
    return sealer, verifier


def _command(sealer: Sealer, torque: float = 0.5) -> tuple[can.Message, int]:
    fresh = sealer.next_freshness("cmd")
    sps = (TorqueSetpoint(1, torque, ControlWord.ENABLE),)
    (frame,) = FD.encode(TorqueCommand(fresh % 256, sps))
    sealer.seal(frame, fresh)
    return frame, fresh


def test_mac_is_truncated_hmac_sha256_over_id_freshness_and_payload() -> None:
    sealer, _ = _pair()
    frame, fresh = _command(sealer)
    ks = session_key(KEY, 0x0102030405060708)
    assert ks == hmac.digest(KEY, b"exo-hil session key v1\0" + bytes(range(1, 9)), "sha256")
    body = bytes(frame.data[2:24])
    want = hmac.digest(ks, CMD.to_bytes(2, "big") + fresh.to_bytes(4, "big") + body, "sha256")
    assert bytes(frame.data[24:32]) == want[:8]
    FD.check_frame(frame)  # the CRC covers the MAC
    assert FD.decode(frame) == FD.decode(frame)


@pytest.mark.parametrize("backend", ["openssl", "python wrapper"])
@settings(max_examples=150, deadline=None)
@given(
    nonce=st.integers(0, (1 << 64) - 1),
    fid=st.sampled_from(sorted(FD.authenticated_ids)),
    freshness=st.integers(0, (1 << 32) - 1),
    seed=st.binary(min_size=64, max_size=64),
)
def test_property_frame_mac_is_its_definition(
    backend: str, nonce: int, fid: int, freshness: int, seed: bytes
) -> None:
    """The MAC from a copy of the keyed HMAC (OpenSSL's C object, or the Python
    wrapper where there is none) is ``HMAC-SHA256(Ks, id || F || body)[:n]``, and it
    follows the session key."""
    sealer = Sealer(FD, KEY, nonce_source=lambda n: nonce.to_bytes(n, "big"))
    if backend == "python wrapper":

        def use_wrapper(ks: bytes) -> None:
            sealer._keyed = hmac.new(ks, digestmod="sha256")

        sealer._use_session_key = use_wrapper  # type: ignore[method-assign]
    ks = session_key(KEY, sealer.new_session())
    k, off, n = FD.mac_span(fid)
    data = bytearray(seed[: off + n])
    got = sealer._mac(fid, freshness, data)
    assert got == frame_mac(ks, fid, freshness, data[k:off], n)
    want = hmac.digest(
        ks, fid.to_bytes(2, "big") + freshness.to_bytes(4, "big") + data[k:off], "sha256"
    )
    assert got == want[:n]
    assert sealer._mac(fid, freshness, data) == got  # the keyed original is left as it was


def testkeyed_hmac_is_openssls_object_where_openssl_backs_hmac() -> None:
    keyed = secoc.keyed_hmac(KEY)
    openssl = getattr(hmac.new(KEY, digestmod="sha256"), "_hmac", None) is not None
    assert isinstance(keyed, hmac.HMAC) is not openssl
    copy = keyed.copy()
    copy.update(b"abc")
    assert copy.digest() == hmac.digest(KEY, b"abc", "sha256")
    assert keyed.digest() == hmac.digest(KEY, b"", "sha256")  # the copy left it unkeyed by "abc"


def test_fresh_frames_pass_once_replays_and_forgeries_fail_and_change_nothing() -> None:
    sealer, verifier = _pair()
    frames = [_command(sealer) for _ in range(300)]  # the 8-bit counter wraps
    for frame, fresh in frames[:280]:
        assert verifier.verify(frame, frame.data[2]) == fresh
    with pytest.raises(E.FreshnessError):  # the same frame again
        verifier.verify(frames[279][0], frames[279][0].data[2])
    # an old frame whose 8-bit counter (30) lies in the window after 279 (23..87 mod 256):
    # the counter alone would take it; its MAC is over freshness 30, not 286
    with pytest.raises(E.MacError):
        verifier.verify(frames[30][0], frames[30][0].data[2])
    forged = can.Message(
        arbitration_id=CMD, data=bytearray(frames[280][0].data), is_fd=True, is_extended_id=False
    )
    forged.data[30] ^= 0x80
    FD.reseal(forged)
    with pytest.raises(E.MacError):
        verifier.verify(forged, forged.data[2])
    for frame, fresh in frames[280:]:  # nothing above moved the reference
        assert verifier.verify(frame, frame.data[2]) == fresh


def test_frames_of_another_session_fail() -> None:
    old, _ = _pair(nonce=1)
    frame, _fresh = _command(old)
    _, verifier = _pair(nonce=2)
    with pytest.raises(E.MacError):
        verifier.verify(frame, frame.data[2])
    with pytest.raises(E.NoSessionError):
        Verifier(FD, KEY).verify(frame, frame.data[2])


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(0, 70), min_size=1, max_size=30))
def test_property_accepted_freshness_is_strictly_monotonic(gaps: list[int]) -> None:
    """Whatever the losses, the verifier accepts a frame iff it is within the window of
    the last accepted one, and then reports exactly the sender's freshness value."""
    sealer, verifier = _pair()
    last = -1
    for gap in gaps:
        for _ in range(gap):
            sealer.next_freshness("cmd")  # lost frames
        frame, fresh = _command(sealer)
        if fresh - last <= verifier.window:
            assert verifier.verify(frame, frame.data[2]) == fresh
            last = fresh
        else:
            with pytest.raises(E.AuthError):
                verifier.verify(frame, frame.data[2])
            return


def test_classic_profile_has_no_mac_but_keeps_freshness() -> None:
    assert not CLASSIC.authenticated_ids
    sealer = Sealer(CLASSIC, KEY)
    verifier = Verifier(CLASSIC, KEY)
    assert not sealer.enabled and not verifier.enabled
    verifier.join(1, sealer.new_session())
    (frame,) = CLASSIC.encode(Sync(0))
    sealer.seal(frame, 0)  # no-op
    assert verifier.verify(frame, 0) == 0
    with pytest.raises(E.FreshnessError):
        verifier.verify(frame, 0)


def test_settings_digest_is_crc16_of_the_float32_values() -> None:
    assert settings_digest([10.0, 20.0]) == settings_digest([10.0, 20.0000001])  # float32
    assert settings_digest([10.0, 20.0]) != settings_digest([30.0, 20.0])
    assert 0 <= settings_digest([1.0] * 10) <= 0xFFFF


def test_protocol_digest_sees_a_swapped_slot() -> None:
    text = FD.dbc_text.replace(" SG_ Node1_Torque : 24|16", " SG_ Node1_Torque : 40|16", 1)
    text = text.replace(" SG_ Node2_Torque : 40|16", " SG_ Node2_Torque : 24|16", 1)
    swapped = Codec.from_text(text, source="swapped.dbc")
    assert swapped.protocol_digest != FD.protocol_digest
    assert Codec.load("exo.dbc").protocol_digest == FD.protocol_digest


# -- keys ----------------------------------------------------------------------------


def test_generate_and_load_key(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "drive.key"
    key = generate_key(path)
    assert len(key) == 32 and stat.S_IMODE(path.stat().st_mode) == 0o600
    assert load_key(path) == (key, False)
    with pytest.raises(KeyFileError, match="already exists"):
        generate_key(path)
    assert generate_key(path, force=True) != key


def test_key_errors_are_one_line(tmp_path: Path) -> None:
    path = tmp_path / "drive.key"
    with pytest.raises(
        KeyFileError, match=r"no key file at .*drive.key: expected the installation"
    ):
        load_key(path)
    generate_key(path)
    os.chmod(path, 0o644)
    with pytest.raises(KeyFileError, match=r"has mode 0644: expected 0600") as info:
        load_key(path)
    assert "\n" not in str(info.value)
    os.chmod(path, 0o600)
    path.write_text("not a key\n")
    with pytest.raises(KeyFileError, match="expected 64 hex digits"):
        load_key(path)
    key, created = load_key(tmp_path / "new.key", create=True)
    assert created and len(key) == 32


def test_key_path_honours_the_environment(tmp_path: Path) -> None:
    assert default_key_path({KEY_ENV: str(tmp_path / "k")}) == tmp_path / "k"
    assert (
        default_key_path({"XDG_CONFIG_HOME": str(tmp_path)}) == tmp_path / "exo-hil" / "drive.key"
    )
    assert os.environ[KEY_ENV] != str(default_key_path({"HOME": "/nonexistent"}))  # tests: private


def test_keygen_cli(tmp_path: Path) -> None:
    path = tmp_path / "k.key"
    res = CliRunner().invoke(cli, ["keygen", "--path", str(path)])
    assert res.exit_code == 0, res.output
    assert res.stdout.splitlines()[0] == f"wrote a new installation key to {path} (mode 0600)"
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    again = CliRunner().invoke(cli, ["keygen", "--path", str(path)])
    assert again.exit_code == 2 and "already exists" in again.output
    assert CliRunner().invoke(cli, ["keygen", "--path", str(path), "--force"]).exit_code == 0
