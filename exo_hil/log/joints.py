"""``/joint_states`` and ``/joint_targets``: ``foxglove.JointStates`` (Foxglove's own
protobuf schema), one message per control cycle with one ``foxglove.JointState`` per
joint, named as in the URDF.

- ``/joint_states``: the measured position (rad) and velocity (rad/s), and as effort
  the torque the drives report as applied (N·m);
- ``/joint_targets``: the desired position and velocity, and the commanded torque.

Written by hand (:class:`JointStatesEncoder`): every joint's sub-message has a fixed
length (its name and three doubles), so a message is one ``struct.pack``.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from exo_hil.log import skeleton, wire
from exo_hil.log.file import SessionLog
from exo_hil.log.messages import Packed
from exo_hil.log.schema import foxglove_schema, message_class

STATES, TARGETS = "/joint_states", "/joint_targets"
SCHEMA_NAME = "foxglove.JointStates"

FloatArray = NDArray[np.float64]
#: (stamp, position, velocity, effort) -> one serialised ``foxglove.JointStates``
Encode = Callable[[bytes, Iterable[float], Iterable[float], Iterable[float]], bytes]


def schema_data() -> bytes:
    """The FileDescriptorSet of ``foxglove.JointStates``."""
    return foxglove_schema("JointStates")


class JointStatesEncoder:
    """Serialises ``foxglove.JointStates`` of a fixed set of joints.

    JointState fields: name 1, position 2, velocity 3, acceleration 4 (not written),
    effort 5; JointStates: timestamp 1, joints 2.

    :meth:`encode` is a function generated for the joint count (the hot path of the
    log, two calls a cycle): the values are unpacked into locals (a numpy array
    through ``tolist``) and one ``struct.pack`` takes each joint's constant head (its
    key, length and name), its three doubles and their tags. A sequence of another
    length than the joints' raises ``ValueError``.
    """

    def __init__(self, names: Sequence[str]) -> None:
        heads = []
        for name in names:
            body_len = len(wire.string_field(1, name)) + 3 * 9  # three tagged doubles
            heads.append(
                wire.tag(2, wire.LEN)
                + wire.varint(body_len)
                + wire.string_field(1, name)
                # the position tag closes the head: a double follows
                + wire.tag(2, wire.I64)
            )
        self.n = n = len(heads)
        fmt = "<" + "".join(f"{len(h)}sdBdBd" for h in heads)
        namespace: dict[str, object] = {f"h{j}": h for j, h in enumerate(heads)}
        namespace.update(pack=struct.Struct(fmt).pack, array=np.ndarray, values=_values)
        lines = ["def encode(stamp, position, velocity, effort):"]
        for kind in ("position", "velocity", "effort"):
            lines.append(
                f"    {kind} = {kind}.tolist() if type({kind}) is array else values({kind})"
            )
            lines.append(f"    if len({kind}) != {n}:")
            lines.append(f"        raise ValueError(wrong({kind!r}, len({kind})))")
        # velocity 3 and effort 5 tags between the doubles
        fields = ", ".join(
            f"h{j}, position[{j}], 0x19, velocity[{j}], 0x29, effort[{j}]" for j in range(n)
        )
        lines.append(f"    return stamp + pack({fields})" if n else "    return stamp")
        namespace["wrong"] = lambda kind, got: f"JointStates {kind}: expected {n} values, got {got}"
        exec("\n".join(lines), namespace)  # the source is built above from constants
        self._encode: Encode = namespace["encode"]  # type: ignore[assignment]

    def encode(
        self,
        stamp: bytes,
        position: Iterable[float],
        velocity: Iterable[float],
        effort: Iterable[float],
    ) -> bytes:
        """One message; ``stamp`` is the timestamp field (:func:`wire.timestamp`); the
        values are sequences (or numpy arrays) of one number per joint."""
        return self._encode(stamp, position, velocity, effort)

    @property
    def encoder(self) -> Encode:
        """:meth:`encode` itself, without the method's call (for the recorder's hot path)."""
        return self._encode


def _values(values: Iterable[float]) -> Sequence[float]:
    """``values`` as a sequence (a list or tuple as it is)."""
    return values if isinstance(values, list | tuple) else list(values)


@dataclass
class JointSeries:
    """The messages of one JointStates topic as arrays, shape (messages, joints)."""

    t_ns: NDArray[np.int64]
    names: list[str]
    position: FloatArray
    velocity: FloatArray
    effort: FloatArray


def decode(data: bytes) -> object:
    """One message as a ``foxglove.JointStates`` object of the protobuf runtime."""
    return message_class(SCHEMA_NAME, schema_data()).FromString(data)


def read(log: SessionLog, topic: str) -> JointSeries:
    """Every message of ``topic``; messages with another joint count than the first
    one are counted in ``log.undecodable`` and left out.

    Columnar (:mod:`exo_hil.log.skeleton`): the messages of one joint set differ
    only in their stamp's varints and their doubles, so each joint's values are
    slices of its layout's byte matrix; what no skeleton takes is parsed one message
    at a time, as :func:`read_reference` does, which this agrees with bit for bit.
    A log read with :func:`reader` for ``topic`` has the series already."""
    cached = log.cache.get(_KEY + topic)
    if isinstance(cached, JointSeries):
        return cached
    whole = Reader(log, topic)
    whole.feed(log.packed(topic))
    return whole.result()


def reader(topic: str) -> Callable[[SessionLog], Reader]:
    """What :func:`~exo_hil.log.file.read_log` streams ``topic`` through."""
    return lambda log: Reader(log, topic)


#: where a streamed topic's series is kept in ``log.cache``
_KEY = "joint series "


class Reader:
    """:func:`read`, batch by batch (a :class:`~exo_hil.log.file.TopicReader`)."""

    def __init__(self, log: SessionLog, topic: str) -> None:
        self.log, self.topic = log, topic
        self.names: list[str] | None = None  #: the first message's joints
        self.times: list[NDArray[np.int64]] = []
        self.rows: list[FloatArray] = []

    def feed(self, messages: Packed) -> None:
        """Decode one batch of the topic's messages."""
        cls = message_class(SCHEMA_NAME, schema_data())
        grouping = skeleton.group(messages, lambda data: _States.of(data, cls))
        alone = skeleton.parse_alone(grouping, messages, cls, _names_and_values)
        which, sks = grouping.which, grouping.skeletons
        decoded = np.flatnonzero(which != skeleton.DAMAGED)
        if self.names is None and len(decoded):
            s0 = int(which[decoded[0]])
            self.names = sks[s0].names if s0 >= 0 else alone[int(decoded[0])][0]
        names = self.names or []
        n = len(names)
        size = np.full(len(messages), -1, dtype=np.int64)  # the joints of each message
        took = which >= 0
        size[took] = np.array([len(sk.names) for sk in sks], dtype=np.int64)[which[took]]
        for i, (joint_names, _) in alone.items():
            size[i] = len(joint_names)
        bad = int((which == skeleton.DAMAGED).sum()) + int(
            np.count_nonzero((size != n) & (which != skeleton.DAMAGED))
        )
        if bad:
            self.log.undecodable[self.topic] = self.log.undecodable.get(self.topic, 0) + bad
        kept = np.flatnonzero((size == n) & (which != skeleton.DAMAGED))
        where = which[kept]
        flat = np.empty((len(kept), n * 3), dtype=np.float64)
        for s, (sk, matrix) in enumerate(zip(sks, grouping.matrices, strict=True)):
            if len(sk.names) != n:
                continue
            flat[where == s] = skeleton.fixed64(matrix, sk.at).view("<f8")
        for j in np.flatnonzero(where < 0).tolist():
            flat[j] = alone[int(kept[j])][1]
        if len(kept):
            self.times.append(messages.t_ns[kept].astype(np.int64))
            self.rows.append(flat)

    def result(self) -> JointSeries:
        """The series of every batch fed."""
        names = self.names or []
        n = len(names)
        flat = np.concatenate(self.rows) if self.rows else np.empty((0, n * 3))
        times = np.concatenate(self.times) if self.times else np.zeros(0, dtype=np.int64)
        shaped = flat.reshape(len(times), n, 3)
        return JointSeries(
            t_ns=times,
            names=names,
            position=shaped[:, :, 0],
            velocity=shaped[:, :, 1],
            effort=shaped[:, :, 2],
        )

    def finish(self) -> None:
        """Keep the series for :func:`read`."""
        self.log.cache[_KEY + self.topic] = self.result()
        self.times, self.rows = [], []


def _names_and_values(m: Any) -> tuple[list[str], list[float]]:
    """A decoded message's joint names and (position, velocity, effort) of each."""
    row: list[float] = []
    for j in m.joints:
        row += (j.position, j.velocity, j.effort)
    return [j.name for j in m.joints], row


@dataclass
class _States(skeleton.Skeleton):
    """One layout of ``foxglove.JointStates``: the joints' names, and per joint the
    offsets of its position, velocity and effort (-1: absent, protobuf's 0.0)."""

    names: list[str]
    at: NDArray[np.int64]

    @classmethod
    def of(cls, data: bytes, message: Any) -> _States | None:
        """The layout of ``data``; None if protobuf does not decode it, it is not laid
        out as :class:`JointStatesEncoder` writes (each field once but the joints, a
        stamp of varints shorter than ten bytes), or the walk does not find the values
        protobuf found."""
        try:
            joints = message.FromString(data).joints
        except Exception:  # the runtime's DecodeError
            return None
        care = skeleton.care_for(data)
        names: list[str] = []
        at: list[int] = []
        try:
            found = skeleton.fields(data, 0, len(data))
            for number, kind, start, end in found:
                if (number, kind) == (1, wire.LEN):
                    stamp = skeleton.once(skeleton.fields(data, start, end), _STAMP)
                    if stamp is None:
                        return None
                    for _, _, a, b in stamp.values():
                        if b - a > 9:  # a longer varint may not parse as any value
                            return None
                        care[a:b] = skeleton.VARINT_BYTE
                elif (number, kind) == (2, wire.LEN):
                    joint = skeleton.once(skeleton.fields(data, start, end), _JOINT)
                    if joint is None:
                        return None
                    name = joint.get(1)
                    names.append(data[name[2] : name[3]].decode() if name else "")
                    for value in (2, 3, 5):
                        f = joint.get(value)
                        at.append(f[2] if f else -1)
                        if f:
                            care[f[2] : f[3]] = skeleton.FREE
                else:
                    return None
            if [f[0] for f in found].count(1) > 1:
                return None
        except (skeleton.Malformed, UnicodeDecodeError):
            return None
        offsets = np.array(at, dtype=np.int64)
        mine = [struct.unpack_from("<d", data, a)[0] if a >= 0 else 0.0 for a in offsets.tolist()]
        theirs = [x for j in joints for x in (j.position, j.velocity, j.effort)]
        same = names == [j.name for j in joints] and struct.pack(
            f"<{len(mine)}d", *mine
        ) == struct.pack(f"<{len(theirs)}d", *theirs)
        return cls(care, names, offsets) if same else None


#: the wire types of ``google.protobuf.Timestamp``'s fields and ``foxglove.JointState``'s
_STAMP = {1: wire.VARINT, 2: wire.VARINT}
_JOINT = {1: wire.LEN, 2: wire.I64, 3: wire.I64, 4: wire.I64, 5: wire.I64}


def read_reference(log: SessionLog, topic: str) -> JointSeries:
    """:func:`read`, one message at a time through the protobuf runtime: the reference
    the columnar reader is tested against."""
    cls = message_class(SCHEMA_NAME, schema_data())
    times: list[int] = []
    rows: list[list[float]] = []
    names: list[str] = []
    n = -1
    bad = 0
    for t_ns, msg in log.decoded(topic, cls):
        joints = msg.joints
        if n < 0:
            n = len(joints)
            names = [j.name for j in joints]
        if len(joints) != n:
            bad += 1
            continue
        row: list[float] = []
        for j in joints:
            row += (j.position, j.velocity, j.effort)
        rows.append(row)
        times.append(t_ns)
    if bad:
        log.undecodable[topic] = log.undecodable.get(topic, 0) + bad
    flat = np.array(rows, dtype=float).reshape(len(rows), max(n, 0), 3)
    return JointSeries(
        t_ns=np.array(times, dtype=np.int64),
        names=names,
        position=flat[:, :, 0],
        velocity=flat[:, :, 1],
        effort=flat[:, :, 2],
    )
