"""The MCAP session recorder (format version 2: protobuf channels, Foxglove-native).

A :class:`SessionRecorder` is a ``can.Listener``: every frame the drive master sends
or receives is handed to :meth:`on_message_received` (frames of other senders to
:meth:`frame` with ``foreign=True``) and written to ``/can``, the frames of
:data:`~exo_hil.log.can.BATCH_CYCLES` cycles in one message. The session also hands
it one record per cycle for the decoded channels.
Removing the recorder (using :class:`NullRecorder`) changes nothing else in a session.

The file is written by foxglove-sdk's MCAP writer (zstd or lz4 chunks of at most
``chunk_size`` bytes, so a killed session loses at most its open chunk). Every
message is serialised by the channel modules of :mod:`exo_hil.log`, which are the
format's contract (see ``docs/log.md``):

======================  ============================  ==================================
topic                   schema (protobuf)             content
======================  ============================  ==================================
``/can``                ``exo_hil.CanFrames``         every frame on the bus
``/joint_states``       ``foxglove.JointStates``      measured position, velocity, torque
``/joint_targets``      ``foxglove.JointStates``      desired position, velocity; command
``/controller``         ``exo_hil.Controller``        the controller's internals per cycle
``/drives``             ``exo_hil.Drives``            per drive state, faults, counters
``/events``             ``foxglove.Log``              state changes, faults, safe stops
``/timing``             ``exo_hil.Timing``            cycle time, jitter, overruns
``/robot_description``  ``exo_hil.RobotDescription``  the URDF, for Foxglove's 3D panel
======================  ============================  ==================================

The format version is the ``exo_hil.log`` metadata record, written first; the
resolved configuration is metadata (``exo_hil.config``) and, with the DBC and the
robot model, attachments, so a log is self-describing.

With ``live`` the same channels also stream to foxglove-sdk's WebSocket server while
the session runs (:mod:`exo_hil.log.live`: its own channels of the per-cycle topics,
one cycle in :data:`LIVE_EVERY`). The file is wrapped by
:class:`exo_hil.log.output.LogFile`, which keeps a write error for :meth:`SessionRecorder._check`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import can

from exo_hil.errors import LogPathError
from exo_hil.log import can as can_channel
from exo_hil.log import controller as controller_channel
from exo_hil.log import drives as drives_channel
from exo_hil.log import events as events_channel
from exo_hil.log import joints as joints_channel
from exo_hil.log import live as live_view
from exo_hil.log import robot as robot_channel
from exo_hil.log import timing as timing_channel
from exo_hil.log import wire
from exo_hil.log.file import FORMAT_METADATA, FORMAT_VERSION
from exo_hil.log.live import LIVE_CAN_EVERY, LIVE_EVERY, parse_live
from exo_hil.log.output import LogFile

__all__ = [
    "CHANNELS",
    "LEVELS",
    "LIVE_CAN_EVERY",
    "LIVE_EVERY",
    "NullRecorder",
    "SessionRecorder",
    "parse_live",
]


#: topic -> (schema name, FileDescriptorSet) of every channel
CHANNELS: dict[str, tuple[str, Callable[[], bytes]]] = {
    can_channel.TOPIC: (can_channel.SCHEMA_NAME, can_channel.schema_data),
    joints_channel.STATES: (joints_channel.SCHEMA_NAME, joints_channel.schema_data),
    joints_channel.TARGETS: (joints_channel.SCHEMA_NAME, joints_channel.schema_data),
    controller_channel.TOPIC: (controller_channel.SCHEMA_NAME, controller_channel.schema_data),
    drives_channel.TOPIC: (drives_channel.SCHEMA_NAME, drives_channel.schema_data),
    events_channel.TOPIC: (events_channel.SCHEMA_NAME, events_channel.schema_data),
    timing_channel.TOPIC: (timing_channel.SCHEMA_NAME, timing_channel.schema_data),
    robot_channel.TOPIC: (robot_channel.SCHEMA_NAME, robot_channel.schema_data),
}

LEVELS = events_channel.LEVELS

#: the last frame time of a closed recorder: no clock gives it
_CLOSED = -(1 << 64)

#: an MCAP message record's bytes beside its data (opcode, length, channel, sequence,
#: log and publish time)
_RECORD = 1 + 8 + 2 + 4 + 8 + 8


def headroom(chunk_size: int) -> int:
    """The bytes below ``chunk_size`` at which the SDK is told to end a chunk: room
    for the message that reaches its size (a larger message first ends the open
    chunk: :meth:`SessionRecorder._fits`). 8 KiB, or a quarter of a small chunk; below
    16 KiB chunks the schema and channel records the SDK writes into a chunk before a
    channel's first message can take more than that."""
    return min(8192, chunk_size // 4)


class SessionRecorder(can.Listener):
    """Writes a session's frames and per-cycle records to an MCAP file (and, with
    ``live``, streams them to Foxglove).

    Parameters
    ----------
    path
        The MCAP file to create (its folder is created too); None: no file (``live``
        only).
    joint_names
        Names of the joints, as in the URDF, for the ``foxglove.JointStates`` channels.
    clock_ns
        Gives the log time of a frame (the session's clock, in ns).
    live
        (host, port) of a Foxglove WebSocket server to start (port 0: any free one;
        :attr:`live_port` says which).
    """

    def __init__(
        self,
        path: str | os.PathLike[str] | None,
        joint_names: Sequence[str],
        *,
        chunk_size: int = 65536,
        compression: str = "zstd",
        clock_ns: Any = None,
        live: tuple[str, int] | None = None,
    ) -> None:
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        import foxglove

        self.path = Path(path) if path is not None else None
        self._file: LogFile | None = None
        self._context = foxglove.Context()
        self._writer: Any = None
        self._server: Any = None
        self.live_port: int | None = None
        if self.path is not None:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                # unbuffered: every write of the SDK reaches the OS at once, so a killed
                # session leaves on disk all that the writer wrote (LogFile answers
                # the position queries itself)
                raw: IO[bytes] = open(self.path, "wb", buffering=0)  # noqa: SIM115
            except OSError as err:
                raise LogPathError(_cannot_create(self.path, err)) from err
            self._file = LogFile(raw, self.path)
            kinds = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4}
            options = MCAPWriteOptions(
                # the SDK ends a chunk once it has reached its size, with the message
                # that reached it: a chunk (and so what a kill loses) stays within
                # ``chunk_size`` with the headroom kept for that message
                chunk_size=chunk_size - headroom(chunk_size),
                compression=kinds.get(compression),
                compression_threads=0,  # measured faster on 2 cores than one per core
                # zstd's level 1, not its default 3: 0.8 µs a cycle less, 1.5 % larger
                compression_level=1 if compression == "zstd" else 0,
                # the reader checks every chunk's CRC, never the data section's
                calculate_data_section_crc=False,
            )
            self._writer = foxglove.open_mcap(
                self._file,
                context=self._context,
                writer_options=options,
                channel_filter=live_view.for_log,
            )
            self._writer.write_metadata(
                FORMAT_METADATA, {"format_version": FORMAT_VERSION, "writer": "exo-hil"}
            )
            self._check()
        #: a message of more data than this first ends the open chunk
        self._big = headroom(chunk_size) - _RECORD
        self._channels: dict[str, Any] = {}
        for topic, (name, data) in CHANNELS.items():
            schema = foxglove.Schema(name=name, encoding="protobuf", data=data())
            self._channels[topic] = foxglove.Channel(
                topic, schema=schema, message_encoding="protobuf", context=self._context
            ).base
        self._live_can: Any = None
        #: the live view's own channels of the per-cycle topics (``live`` only)
        self._live: dict[str, Any] = {}
        self._live_now = False  # this cycle's messages go to the live view too
        self._live_cycles = 0
        ch = self._channels
        self._log_can = ch[can_channel.TOPIC].log
        self._log_states = ch[joints_channel.STATES].log
        self._log_targets = ch[joints_channel.TARGETS].log
        self._log_controller = ch[controller_channel.TOPIC].log
        self._log_drives = ch[drives_channel.TOPIC].log
        self._log_timing = ch[timing_channel.TOPIC].log
        self._encode_joints = joints_channel.JointStatesEncoder(joint_names).encoder
        self._controller = controller_channel.ControllerEncoder()
        self._timing = timing_channel.TimingEncoder()
        self._drives_static = drives_channel.static_part([], [], [])
        self._batch = can_channel.CanBatch()
        # the batch's parts (emptied in place), kinds and stamp, for the hot path
        self._parts = self._batch.parts
        self._heads = self._batch.heads
        self._can_stamp = b""
        self._batch_ns = -1  # the log time of the batch: its first frame's
        self._frame_ns = -1  # the time of the last frame
        self._frame_times = 0  # the log times in the batch so far
        self._batches = 0
        self._stamp_ns = -1
        self._stamp = b""
        self._clock_ns = clock_ns
        self.last_ns = 0
        self.closed = False
        self.messages = 0
        if live is not None:
            self._start_live(foxglove, live)

    def _start_live(self, foxglove: Any, live: tuple[str, int]) -> None:
        host, port = live
        self._live = live_view.channels(foxglove, self._context, CHANNELS)
        self._live_can = self._live.pop(can_channel.TOPIC)
        self._live_now = True
        try:
            self._server = live_view.start_server(foxglove, self._context, host, port)
        except Exception as err:  # the SDK's own error: port in use, bad host ...
            self.close()
            raise LogPathError(f"--live {host}:{port}: cannot start the live view: {err}") from err
        self.live_port = int(self._server.port)

    def use_clock(self, clock_ns: Any) -> None:
        """Take the log time of frames from ``clock_ns()`` (the session's clock, ns)."""
        self._clock_ns = clock_ns

    # ----------------------------------------------------------------- writing
    def _check(self) -> None:
        """Raise the log file's first write error, once."""
        f = self._file
        if f is not None and f.error is not None and not f.reported:
            f.reported = True
            raise f.failure()

    def _fits(self) -> None:
        """End the open chunk before a message too large for the headroom, so that no
        chunk grows past ``chunk_size`` (the rare ones: the URDF, a long event, a
        flood of foreign frames in a ``/can`` batch)."""
        if self._writer is not None:
            self._writer.flush()
            self._check()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Store a metadata record (e.g. the resolved config)."""
        if self._writer is not None:
            self._writer.write_metadata(name, dict(data))
            self._check()

    def add_attachment(self, name: str, media_type: str, data: bytes, t_ns: int = 0) -> None:
        """Attach a file (config, DBC, URDF)."""
        if self._writer is not None:
            self._writer.attach(
                log_time=t_ns, create_time=t_ns, name=name, media_type=media_type, data=data
            )
            self._check()

    def robot_description(self, urdf: str, t_ns: int = 0) -> None:
        """Write the URDF to ``/robot_description`` (for Foxglove's 3D panel)."""
        data = robot_channel.encode(urdf)
        if len(data) > self._big:
            self._fits()
        self._channels[robot_channel.TOPIC].log(data, t_ns)
        self.messages += 1

    def on_message_received(self, msg: can.Message) -> None:
        """Log one frame of this session (the master's or its drives'): :meth:`frame`
        with ``foreign=False``, written out for the hot path (a dozen a cycle)."""
        clock = self._clock_ns
        t_ns = clock() if clock is not None else int(msg.timestamp * 1e9)
        if t_ns != self._frame_ns:  # the first frame of a log time (or after close)
            if self.closed:
                return
            self._next_cycle(t_ns)
        data = msg.data
        key = (
            msg.arbitration_id,
            msg.is_rx,
            len(data),
            msg.is_extended_id,
            msg.is_fd,
            msg.bitrate_switch,
            msg.is_error_frame,
            False,
        )
        try:
            prefix, fields = self._heads[key]
        except KeyError:
            prefix, fields = self._batch.head(key)
        self._parts += (prefix, self._can_stamp, fields, bytes(data))

    def frame(self, msg: can.Message, *, foreign: bool = False) -> None:
        """Log one frame; direction ``rx`` unless python-can marked it sent by us;
        ``foreign``: put on the bus by another node than this session's."""
        if self.closed:
            return
        t_ns = self._clock_ns() if self._clock_ns is not None else int(msg.timestamp * 1e9)
        if t_ns != self._frame_ns:
            self._next_cycle(t_ns)
        data = msg.data
        key = (
            msg.arbitration_id,
            bool(msg.is_rx),
            len(data),
            msg.is_extended_id,
            msg.is_fd,
            msg.bitrate_switch,
            msg.is_error_frame,
            foreign,
        )
        prefix, fields = self._batch.head(key)
        self._parts += (prefix, self._can_stamp, fields, bytes(data))

    def _next_cycle(self, t_ns: int) -> None:
        """Frames of a new log time: a ``/can`` message holds :data:`BATCH_CYCLES`."""
        self._frame_ns = t_ns
        self._frame_times += 1
        if self._frame_times > can_channel.BATCH_CYCLES and self._parts:
            self._flush_can()
        if not self._parts:
            self._batch_ns = t_ns
            self._frame_times = 1
        self._can_stamp = self._batch.at(t_ns)

    def _flush_can(self) -> None:
        data = self._batch.take()
        t_ns = self._batch_ns
        if len(data) > self._big:
            self._fits()
        self._log_can(data, t_ns)
        self.messages += 1
        self.last_ns = max(self.last_ns, self._frame_ns)
        if self._live_can is not None:
            self._batches += 1
            if self._batches % live_view.LIVE_CAN_EVERY == 0:
                self._live_can.log(data, t_ns)

    def on_foreign_frame(self, msg: can.Message) -> None:
        """Log a frame another sender put on the bus (``foreign``): a frame of an id only
        the master sends, or of an id the DBC does not know."""
        self.frame(msg, foreign=True)

    def joint_state(
        self,
        topic: str,
        t_ns: int,
        position: Iterable[float],
        velocity: Iterable[float],
        effort: Iterable[float],
    ) -> None:
        """Write a ``foxglove.JointStates`` to ``/joint_states`` or ``/joint_targets``."""
        if t_ns != self._stamp_ns:  # every record of a cycle has its time: once
            self._stamp_ns = t_ns
            self._stamp = wire.timestamp(1, t_ns)
        data = self._encode_joints(self._stamp, position, velocity, effort)
        if len(data) > self._big:
            self._fits()
        (self._log_states if topic == joints_channel.STATES else self._log_targets)(data, t_ns)
        self.messages += 1
        self.last_ns = t_ns
        if self._live_now:
            self._live[topic].log(data, t_ns)

    def controller(
        self,
        t_ns: int,
        cycle: int,
        phase: str,
        controller: str,
        solve_time_s: float,
        info: Mapping[str, Any],
    ) -> None:
        """Write the controller's internals of one cycle to ``/controller``."""
        data = self._controller.encode(cycle, phase, controller, solve_time_s, info)
        if len(data) > self._big:
            self._fits()
        self._log_controller(data, t_ns)
        self.messages += 1
        if self._live_now:
            self._live[controller_channel.TOPIC].log(data, t_ns)

    def drive_states(
        self, nodes: Sequence[int], states: Sequence[str], faults: Sequence[int]
    ) -> None:
        """Set the drives' nodes, state names and fault bits of the next ``/drives``."""
        self._drives_static = drives_channel.static_part(nodes, states, faults)

    def drives(
        self,
        t_ns: int,
        cycle: int,
        command_counter: Sequence[int],
        rejected: int,
        *,
        clamped: Sequence[int] = (),
        drive_clamps: Sequence[int] = (),
        drive_rejects: Sequence[int] = (),
    ) -> None:
        """Write one ``/drives`` message (states and faults from :meth:`drive_states`)."""
        if clamped or drive_clamps or drive_rejects:
            data = drives_channel.encode(
                cycle,
                self._drives_static,
                command_counter,
                rejected,
                clamped=clamped,
                drive_clamps=drive_clamps,
                drive_rejects=drive_rejects,
            )
        else:  # every cycle but the last
            data = drives_channel.encode_cycle(
                cycle, self._drives_static, command_counter, rejected
            )
        if len(data) > self._big:
            self._fits()
        self._log_drives(data, t_ns)
        self.messages += 1

    def timing(
        self,
        t_ns: int,
        cycle: int,
        phase: str,
        cycle_time_s: float,
        jitter_s: float,
        overruns: int,
        parts: timing_channel.Parts = timing_channel.NO_PARTS,
        cpu_s: float = 0.0,
    ) -> None:
        """Write one ``/timing`` message (the end of a cycle: a failed write raises here);
        ``parts``: where the cycle's time went (:data:`exo_hil.log.timing.PARTS`),
        ``cpu_s``: the thread's processor time since the last one (realtime) [s]."""
        data = self._timing.encode(cycle, phase, cycle_time_s, jitter_s, overruns, parts, cpu_s)
        self._log_timing(data, t_ns)
        self.messages += 1
        if self._live:
            if self._live_now:
                self._live[timing_channel.TOPIC].log(data, t_ns)
            self._live_cycles += 1
            self._live_now = self._live_cycles % live_view.LIVE_EVERY == 0
        if self._file is not None and self._file.error is not None:
            self._check()

    def event(self, t_ns: int, level: str, message: str, name: str = "exo_hil") -> None:
        """Write a ``foxglove.Log`` entry to ``/events``."""
        data = events_channel.encode(t_ns, level, message, name)
        if len(data) > self._big:
            self._fits()
        self._channels[events_channel.TOPIC].log(data, t_ns)
        self.messages += 1
        self._check()

    def stop(self) -> None:
        """python-can Listener hook: same as :meth:`close`."""
        self.close()

    def close(self) -> None:
        """Write the last ``/can`` batch, finish the file (summary, footer) and stop
        the live view. Safe to call twice.

        After a write error it only closes the file: the error was raised once,
        where it was found, and the file ends at its last complete chunk."""
        if self.closed:
            return
        if self._parts:
            self._flush_can()
        self.closed = True
        self._frame_ns = _CLOSED  # the next frame's time differs: it sees ``closed``
        try:
            if self._server is not None:
                self._server.stop()
            if self._writer is not None:
                self._writer.close()
        except RuntimeError:  # the SDK's own error: after a failed write (raised below)
            if self._file is None or self._file.error is None:
                raise
        finally:
            if self._file is not None:
                self._file.close()
        if self._file is not None and self._file.error is not None and not self._file.reported:
            self._file.reported = True
            raise self._file.failure()


class NullRecorder(can.Listener):
    """A recorder that records nothing (``--log none``)."""

    path: Path | None = None
    closed = False
    messages = 0
    live_port: int | None = None

    def on_message_received(self, msg: can.Message) -> None:
        """Drop the frame."""

    def frame(self, msg: can.Message, *, foreign: bool = False) -> None:
        """Drop the frame."""

    def on_foreign_frame(self, msg: can.Message) -> None:
        """Drop the frame."""

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Drop the metadata."""

    def add_attachment(self, name: str, media_type: str, data: bytes, t_ns: int = 0) -> None:
        """Drop the attachment."""

    def robot_description(self, urdf: str, t_ns: int = 0) -> None:
        """Drop the URDF."""

    def joint_state(
        self,
        topic: str,
        t_ns: int,
        position: Iterable[float],
        velocity: Iterable[float],
        effort: Iterable[float],
    ) -> None:
        """Drop the record."""

    def controller(
        self,
        t_ns: int,
        cycle: int,
        phase: str,
        controller: str,
        solve_time_s: float,
        info: Mapping[str, Any],
    ) -> None:
        """Drop the record."""

    def drive_states(
        self, nodes: Sequence[int], states: Sequence[str], faults: Sequence[int]
    ) -> None:
        """Drop the states."""

    def drives(
        self,
        t_ns: int,
        cycle: int,
        command_counter: Sequence[int],
        rejected: int,
        *,
        clamped: Sequence[int] = (),
        drive_clamps: Sequence[int] = (),
        drive_rejects: Sequence[int] = (),
    ) -> None:
        """Drop the record."""

    def timing(
        self,
        t_ns: int,
        cycle: int,
        phase: str,
        cycle_time_s: float,
        jitter_s: float,
        overruns: int,
        parts: timing_channel.Parts = timing_channel.NO_PARTS,
        cpu_s: float = 0.0,
    ) -> None:
        """Drop the record."""

    def event(self, t_ns: int, level: str, message: str, name: str = "exo_hil") -> None:
        """Drop the event."""

    def close(self) -> None:
        """Nothing to close."""


def _cannot_create(path: Path, err: OSError) -> str:
    """The one line for a log that cannot be created, naming the file on its way that
    stands where a folder must be, if one does."""
    if isinstance(err, (FileExistsError, NotADirectoryError)):
        for folder in reversed(path.parents):
            if folder.exists() and not folder.is_dir():
                return (
                    f"{path}: cannot create the session log: {folder} is a file, expected a folder"
                )
    return f"{path}: cannot create the session log: {err.strerror or err}"
