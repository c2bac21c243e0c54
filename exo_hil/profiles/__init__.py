"""Drive profiles: what the master speaks to the joint drives, and the drives back.

A profile (:class:`DriveProfile`, chosen by ``drives.profile`` / ``--profile``) gives

- the frames and their DBC (attached to every log, so ``report`` and ``cantools``
  read them);
- the bus-load schedule of one control cycle and the check that it fits;
- the drive master (:class:`MasterPort`): bring-up and shutdown, the limits
  read-back, the enable sequence, the cyclic exchange, fault reporting and the safe
  stop, in the vocabulary of :mod:`exo_hil.can.messages`;
- the bus side of the virtual exoskeleton (:func:`firmware_sim.profiles.virtual_exoskeleton`);
- the codec that turns a log's frames back into commands and statuses for the audit.

The session, controller, recorder and conformance suite see only :class:`MasterPort`.

==========  ===========================================  ==========================
profile     protocol                                     module
==========  ===========================================  ==========================
``exo``     exo-hil's own (``dbc/exo.dbc``, E2E-protected)  :mod:`exo_hil.profiles.exo_master`
``cia402``  CANopen CiA 301 / CiA 402, classic CAN         :mod:`.cia402_master`
``moteus``  mjbots moteus register protocol, CAN FD        :mod:`.moteus_master`
==========  ===========================================  ==========================
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Sequence
from typing import Any, ClassVar, Protocol

import can

from exo_hil.can.busload import BusLoadReport
from exo_hil.can.messages import ControlWord, DriveState, DriveStatus, Param, StopReason
from exo_hil.config.schema import Config
from exo_hil.errors import ConfigError

PROFILES = ("exo", "cia402", "moteus")
#: the conformance suite's E2E checks (CRC, counter, data id, DLC, range, unknown id,
#: burst): they apply only to a protocol with E2E protection
E2E_CHECK_IDS = (
    "E2E-CRC-01", "E2E-CTR-01", "E2E-REP-01", "E2E-DID-01", "E2E-DLC-01", "E2E-RNG-01",
    "E2E-UNK-01", "E2E-BURST-01",
)  # fmt: skip
#: the conformance suite's authentication checks (MAC, freshness, session start, parameter
#: writes): they apply only to a protocol with authentication (exo's, with a key)
AUTH_CHECK_IDS = ("AUTH-MAC-01", "AUTH-FRESH-01", "AUTH-START-01", "AUTH-PARAM-01", "AUTH-PARAM-02")


class MasterPort(Protocol):
    """What the session needs of a drive master (any profile).

    A master whose drives cannot report every parameter of the session's read-back
    (a moteus has no slew limit) lists those it can in a ``readback`` attribute (a
    set of :class:`~exo_hil.can.messages.Param`); the session then says which
    settings went unverified.

    The session's checks that need more than this (the bus watch, the echoed command
    counters, the settings digests: :data:`exo_hil.runtime.session.MASTER_CHECKS`)
    are applied where the master has what they use; a master whose drives cannot
    support one says why in an ``unsupported_checks`` attribute (name -> reason), and
    the session logs it once and skips the check.
    """

    counters: Any  #: a :class:`~exo_hil.profiles.polling.MasterCounters`
    statuses: list[DriveStatus | None]
    interrupted: bool

    def wait_for_drives(self, timeout_s: float, sync_period_s: float) -> None: ...

    def read_param(self, node: int, param: Param, timeout_s: float = 0.5) -> float: ...

    def send_sync(self) -> None: ...

    def send_torques(
        self,
        torques_nm: Sequence[float],
        control: ControlWord | Sequence[ControlWord],
        *,
        then_sync: bool = False,
    ) -> int: ...

    def collect_statuses(self, timeout_s: float) -> list[DriveStatus]: ...

    def send_estop(self, reason: StopReason) -> None: ...

    def states(self) -> list[DriveState | None]: ...

    def status_lsb(self, node: int, signal: str) -> float:
        """The resolution of ``node``'s reported ``signal`` ("Torque", "Position",
        "Velocity", SI units): the tolerance of the session's per-cycle report checks."""
        ...


class DriveProfile(abc.ABC):
    """One drive protocol, on both sides of the bus (see the module docstring)."""

    name: ClassVar[str]
    #: whether the bus must be opened for CAN FD
    is_fd: ClassVar[bool]

    #: conformance check id -> why it does not apply to this profile's drives
    not_applicable: ClassVar[dict[str, str]] = {}

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg

    @abc.abstractmethod
    def check(self) -> BusLoadReport:
        """Refuse limits the frames cannot carry and a schedule over the bus-load budget
        (:class:`~exo_hil.can.errors.BusLoadError`, exit 3); return the schedule."""

    @abc.abstractmethod
    def schedule(self, rate_hz: float, node_ids: Sequence[int], budget: float) -> BusLoadReport:
        """The bus load of one cycle per ``1 / rate_hz`` for ``node_ids``."""

    def resolution(self, param: Param) -> float:
        """The step of ``param`` on this protocol's wire (0: exact up to float32): how
        far a read-back may lie below (a limit) or above (a window's lower end) the
        configured value."""
        return 0.0

    def check_load(self, load: BusLoadReport) -> None:
        """Raise :class:`~exo_hil.can.errors.BusLoadError` when ``load`` is over budget."""
        load.check()

    @abc.abstractmethod
    def attachments(self) -> dict[str, str]:
        """Files attached to the session log: the DBC (and the profile's other
        descriptions, e.g. the EDS), by name."""

    @abc.abstractmethod
    def master(
        self,
        bus: can.BusABC,
        *,
        listener: can.Listener | None = None,
        service: Callable[[], object] | None = None,
        key: bytes | None = None,
    ) -> MasterPort:
        """The drive master for ``cfg.robot.node_ids`` on ``bus``. ``key``: the
        installation key of an authenticated protocol (``exo``: the session start and
        the MACs); a profile without authentication (``cia402``, ``moteus``) ignores it."""

    @abc.abstractmethod
    def log_codec(self, attachments: dict[str, bytes]) -> Any:
        """The codec the limits audit decodes a log's frames with (``decode(frame)`` to
        :class:`~exo_hil.can.messages.TorqueCommand` / ``DriveStatus``)."""


def status_lsb(codec: Any, node: int, signal: str) -> float:
    """The resolution of ``signal`` in ``node``'s DriveStatus frame (its DBC scale); a
    drive profile's log codec (:meth:`exo_hil.profiles.DriveProfile.log_codec`, no DBC
    of DriveStatus frames) says it itself (``status_lsb``)."""
    own = getattr(codec, "status_lsb", None)
    if own is not None:
        return float(own(node, signal))
    frame_id = codec.frame_id(DriveStatus, node)
    message = codec.database.get_message_by_frame_id(frame_id)
    return float(abs(message.get_signal_by_name(signal).scale))


def drive_profile(cfg: Config, name: str | None = None) -> DriveProfile:
    """The profile ``name`` (default ``cfg.drives.profile``) for ``cfg``."""
    name = name or cfg.drives.profile
    if name == "exo":
        from exo_hil.profiles.exo import ExoProfile

        return ExoProfile(cfg)
    if name == "cia402":
        from exo_hil.profiles.cia402 import Cia402Profile

        return Cia402Profile(cfg)
    if name == "moteus":
        from exo_hil.profiles.moteus import MoteusProfile

        return MoteusProfile(cfg)
    raise ConfigError(f"drives.profile: expected one of {', '.join(PROFILES)}, got {name!r}")


__all__ = [
    "AUTH_CHECK_IDS",
    "E2E_CHECK_IDS",
    "PROFILES",
    "DriveProfile",
    "MasterPort",
    "drive_profile",
    "status_lsb",
]
