"""What a default session's log must show, read with Foxglove's own published schemas
(``foxglove-schemas-protobuf``), not with the project's readers."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.Log_pb2 import Log
from google.protobuf import descriptor_pb2
from mcap.reader import make_reader

from exo_hil.config import load_config
from exo_hil.errors import UnreadableLogError
from exo_hil.log import can as can_channel
from exo_hil.log import controller as controller_channel
from exo_hil.log import drives as drives_channel
from exo_hil.log import timing as timing_channel
from exo_hil.log.file import read_log
from exo_hil.log.layout import LAYOUT_KEYS, TITLE_KEY, app_layout, layout_json, message_paths
from exo_hil.log.schema import message_class
from exo_hil.runtime.session import SessionResult

REPO = Path(__file__).resolve().parents[2]
TOPICS = {
    "/can": "exo_hil.CanFrames",
    "/joint_states": "foxglove.JointStates",
    "/joint_targets": "foxglove.JointStates",
    "/controller": "exo_hil.Controller",
    "/drives": "exo_hil.Drives",
    "/events": "foxglove.Log",
    "/timing": "exo_hil.Timing",
    "/robot_description": "exo_hil.RobotDescription",
}


def _urdf_joints(urdf: str) -> list[str]:
    return re.findall(r'<joint name="([^"]+)" type="(?:revolute|continuous)"', urdf)


def test_every_channel_is_protobuf_with_its_schema_in_the_file(
    default_log: tuple[Path, SessionResult],
) -> None:
    path, _ = default_log
    with path.open("rb") as f:  # the mcap package's own indexed reader: a finished file
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        channels = {ch.topic: ch for ch in summary.channels.values()}
        assert set(channels) == set(TOPICS)
        for topic, ch in channels.items():
            schema = summary.schemas[ch.schema_id]
            assert ch.message_encoding == "protobuf", topic
            assert (schema.name, schema.encoding) == (TOPICS[topic], "protobuf")
            fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
            assert any(
                f"{f.package}.{m.name}" == schema.name for f in fds.file for m in f.message_type
            )
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        assert all(counts.get(ch.id, 0) > 0 for ch in channels.values())
        attachments = {a.name for a in reader.iter_attachments()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert {"config.toml", "exo.dbc", "exo5.urdf"} <= attachments
    assert metadata["exo_hil.log"]["format_version"] == "2"
    assert "toml" in metadata["exo_hil.config"]


def test_joint_channels_decode_as_foxglove_joint_states_named_as_in_the_urdf(
    default_log: tuple[Path, SessionResult],
) -> None:
    path, result = default_log
    log = read_log(path)
    urdf = log.attachments["exo5.urdf"].decode()
    names = _urdf_joints(urdf)
    assert len(names) == 5
    for topic in ("/joint_states", "/joint_targets"):
        raw = log.raw(topic)
        assert len(raw) >= result.run_cycles > 0
        for t_ns, data in raw[:: max(1, len(raw) // 50)]:
            msg = JointStates.FromString(data)
            assert [j.name for j in msg.joints] == names
            assert msg.timestamp.seconds * 10**9 + msg.timestamp.nanos == t_ns


def test_events_decode_as_foxglove_log(default_log: tuple[Path, SessionResult]) -> None:
    path, result = default_log
    messages = [Log.FromString(d) for _, d in read_log(path).raw("/events")]
    assert [m.message for m in messages[:-1]] == result.events
    assert messages[-1].message.startswith("session ended")
    assert {m.level for m in messages} <= {Log.DEBUG, Log.INFO, Log.WARNING, Log.ERROR, Log.FATAL}
    assert all(m.name == "exo_hil" for m in messages)


def test_the_robot_description_is_the_attached_urdf_with_visuals(
    default_log: tuple[Path, SessionResult],
) -> None:
    log = read_log(default_log[0])
    ((_, data),) = log.raw("/robot_description")
    cls = message_class("exo_hil.RobotDescription", _schema_data(log.path, "/robot_description"))
    urdf = cls.FromString(data).data
    assert _urdf_joints(urdf) == _urdf_joints(log.attachments["exo5.urdf"].decode())
    assert urdf.count("<visual>") >= 5 and "mesh" not in urdf  # self-contained geometry


def _schema_data(path: Path, topic: str) -> bytes:
    """The schema data the file stores for ``topic`` (read by the mcap package)."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    (ch,) = [c for c in summary.channels.values() if c.topic == topic]
    return bytes(summary.schemas[ch.schema_id].data)


def test_the_project_channels_read_back_what_the_session_did(
    default_log: tuple[Path, SessionResult],
) -> None:
    path, result = default_log
    log = read_log(path)
    frames = can_channel.read(log)
    assert len(frames) >= result.frames_sent + result.frames_received
    assert sum(1 for f in frames if not f[6]) >= result.frames_sent
    timing = timing_channel.read(log)
    assert list(timing.cycle) == sorted(timing.cycle) and len(timing.cycle) >= result.run_cycles
    ctrl = controller_channel.read(log)
    assert ctrl.phase.count("run") == result.run_cycles
    assert set(ctrl.controller) == {"mfacc"}
    last = drives_channel.last(log)
    assert last is not None and last.drive_clamps == result.drive_clamps
    assert last.node == [1, 2, 3, 4, 5] and len(last.state) == 5


def test_timing_says_where_each_cycle_went(default_log: tuple[Path, SessionResult]) -> None:
    """``/timing``'s parts of a lockstep cycle: each >= 0, together its cycle time,
    no slot wait (the SYNC leaves with the command), and the control part holds the
    law's own step (``/controller``'s solve time, same cycle)."""
    path, _ = default_log
    log = read_log(path)
    ts = timing_channel.read(log)
    parts = np.stack([getattr(ts, f"{name}_s") for name in timing_channel.PARTS])
    assert parts.shape == (4, len(ts.cycle)) and (parts >= 0.0).all()
    assert np.allclose(parts.sum(axis=0), ts.cycle_time_s, rtol=1e-9, atol=1e-12)
    assert (ts.slot_s == 0.0).all() and (ts.cpu_s == 0.0).all()  # (both: realtime only)
    assert (ts.read_s > 0.0).all() and (ts.control_s > 0.0).all() and (ts.log_s > 0.0).all()
    control = dict(zip(ts.cycle.tolist(), ts.control_s.tolist(), strict=True))
    steps = [controller_channel.record(t, data) for t, data in log.raw("/controller")]
    assert sum(r.cycle in control for r in steps) >= len(control) - 1
    assert all(control[r.cycle] >= r.solve_time_s for r in steps if r.cycle in control)


def test_the_shipped_layout_is_the_layout_of_example3() -> None:
    shipped = (REPO / "foxglove" / "exo-hil-example3.json").read_text(encoding="utf-8")
    assert shipped == layout_json(load_config(None, environ={}))


def _layout_paths(layout: object) -> list[tuple[str, str]]:
    """(key, value) of every string in the layout that names a topic."""
    out: list[tuple[str, str]] = []
    if isinstance(layout, dict):
        for key, value in layout.items():
            if isinstance(value, str) and value.startswith("/"):
                out.append((key, value))
            else:
                out += _layout_paths(value)
    elif isinstance(layout, list):
        for value in layout:
            out += _layout_paths(value)
    return out


_PATH = re.compile(
    r"(?P<topic>/[A-Za-z_/]+)(?P<fields>(?:\.[A-Za-z_]+(?:\[[^\]]*\])?(?:\{[^}]*\})?)*)(?P<mod>\.@\w+)?"
)


def test_every_topic_and_message_path_of_the_layout_exists_in_a_session_log(
    default_log: tuple[Path, SessionResult],
) -> None:
    path, _ = default_log
    log = read_log(path)
    named = _layout_paths(_layout())
    assert {v for _, v in named} >= set(message_paths(load_config(None, environ={})))
    urdf_joints = _urdf_joints(log.attachments["exo5.urdf"].decode())
    for key, value in named:
        m = _PATH.fullmatch(value)
        assert m is not None, value
        topic = m["topic"]
        assert log.raw(topic), f"{key}: {value}: no messages on {topic}"
        if not m["fields"]:
            continue
        if topic == timing_channel.TOPIC:
            # .field: a number of the log's own exo_hil.Timing schema, as it was written
            assert log.channels[topic][0] == timing_channel.SCHEMA_NAME, value
            cls = message_class(timing_channel.SCHEMA_NAME, _schema_data(log.path, topic))
            field = cls.DESCRIPTOR.fields_by_name[m["fields"].removeprefix(".")]
            assert field.type == field.TYPE_DOUBLE and m["mod"] is None, value
            continue
        assert log.channels[topic][0] == "foxglove.JointStates", value
        msg = JointStates.FromString(log.raw(topic)[-1][1])
        # .joints[:]{name=="X"}.field: X is a joint of the URDF and of the message
        joint, field = re.fullmatch(
            r'\.joints\[:\]\{name=="([^"]+)"\}\.(\w+)', m["fields"]
        ).groups()  # type: ignore[union-attr]
        assert joint in urdf_joints and joint in [j.name for j in msg.joints]
        assert field in {f.name for f in msg.joints[0].DESCRIPTOR.fields}
        assert m["mod"] in (None, ".@derivative")


def test_a_log_of_another_format_version_is_refused_in_one_line(tmp_path: Path) -> None:
    from exo_hil.runtime.recorder import SessionRecorder

    path = tmp_path / "v1.mcap"
    rec = SessionRecorder(path, ["a"])
    rec._writer.write_metadata("exo_hil.log", {"format_version": "1"})  # as a v1 log reads
    rec.event(1, "info", "x")
    rec.close()
    with pytest.raises(UnreadableLogError) as err:
        read_log(path)
    text = str(err.value)
    assert "\n" not in text
    assert "format version 1" in text and "reads format version 2" in text


def _layout() -> dict[str, Any]:
    return json.loads((REPO / "foxglove" / "exo-hil-example3.json").read_text(encoding="utf-8"))  # type: ignore[no-any-return]


def _leaves(tree: object) -> list[str]:
    """The panel ids of a react-mosaic tree, checking every split node on the way: a
    split has ``first``, ``second``, a ``direction`` and a ``splitPercentage`` in
    (0, 100) and nothing else; a leaf is a panel id."""
    if isinstance(tree, str):
        return [tree]
    assert isinstance(tree, dict), tree
    assert set(tree) <= {"first", "second", "direction", "splitPercentage"}, tree
    assert tree["direction"] in ("row", "column")
    assert 0 < tree["splitPercentage"] < 100
    return _leaves(tree["first"]) + _leaves(tree["second"])


def test_the_layout_is_a_foxglove_layout_file() -> None:
    """The app's layout file (what *Import from file…* reads and the app exports):
    ``configById``, ``globalVariables``, ``userNodes``, ``playbackConfig`` and the
    mosaic ``layout``; every panel id ``Type!name`` with an app panel type, in the
    tree exactly once and in ``configById``; every setting a key of Foxglove's own
    panel schemas (foxglove-sdk's generated layout classes)."""
    import foxglove.layouts as fl

    layout = _layout()
    assert tuple(layout) == LAYOUT_KEYS
    assert layout["globalVariables"] == {} and layout["userNodes"] == {}
    assert layout["playbackConfig"] == {"speed": 1}
    leaves = _leaves(layout["layout"])
    assert len(leaves) == len(set(leaves)) == len(layout["configById"])
    assert set(leaves) == set(layout["configById"])
    kinds = [re.fullmatch(r"(3D|Plot|RosOut)![a-z0-9_-]+", panel_id) for panel_id in leaves]
    assert all(kinds), leaves
    n = len(load_config(None, environ={}).robot.joints)
    # 3 plots a joint and the cycle's timing
    assert sorted(k[1] for k in kinds if k) == ["3D"] + ["Plot"] * (3 * n + 1) + ["RosOut"]
    # every key one of Foxglove's schema's (None-valued fields list them all)
    known = {
        "3D": set(fl.ThreeDeeConfig()._to_dict()),
        "Plot": set(fl.PlotConfig()._to_dict()),
        "RosOut": set(fl.LogConfig()._to_dict()),
    }
    urdf_keys = set(fl.BaseRendererUrdfLayerSettings()._to_dict())
    grid_keys = set(fl.BaseRendererGridLayerSettings()._to_dict())
    series_keys = set(fl.PlotSeries()._to_dict())
    for panel_id, config in layout["configById"].items():
        kind = panel_id.split("!", 1)[0]
        assert isinstance(config[TITLE_KEY], str) and config[TITLE_KEY], panel_id
        assert set(config) - {TITLE_KEY} <= known[kind], (panel_id, set(config) - known[kind])
        if kind == "3D":
            for key, layer in config["layers"].items():
                assert layer["instanceId"] == key and layer["visible"] is True
                allowed = urdf_keys if layer["layerId"] == "foxglove.Urdf" else grid_keys
                assert set(layer) <= allowed, set(layer) - allowed
        elif kind == "Plot":
            for series in config["paths"]:  # the app's PlotPath requires both
                assert set(series) <= series_keys, set(series) - series_keys
                assert series["enabled"] is True and series["timestampMethod"] == "receiveTime"


def test_a_split_of_n_items_becomes_nested_binary_splits_of_its_proportions() -> None:
    import foxglove.layouts as fl

    panels = [fl.PlotPanel(title=f"p{k}", config=fl.PlotConfig()) for k in range(3)]
    sdk = fl.Layout(
        content=fl.SplitContainer(
            direction="column",
            items=[
                fl.SplitItem(proportion=w, content=p)
                for w, p in zip((1, 2, 1), panels, strict=True)
            ],
        )
    )
    out = app_layout(json.loads(sdk.to_json()))
    assert out["layout"] == {
        "first": "Plot!p0",
        "second": {
            "first": "Plot!p1",
            "second": "Plot!p2",
            "direction": "column",
            "splitPercentage": pytest.approx(200 / 3),
        },
        "direction": "column",
        "splitPercentage": 25.0,
    }
    assert [c[TITLE_KEY] for c in out["configById"].values()] == ["p0", "p1", "p2"]
    twins = fl.Layout(
        content=fl.SplitContainer(items=[fl.SplitItem(content=p) for p in panels[:1] * 2])
    )
    assert list(app_layout(json.loads(twins.to_json()))["configById"]) == ["Plot!p0", "Plot!p0-2"]
    with pytest.raises(ValueError, match="expected a panel of"):
        app_layout(json.loads(fl.Layout(content=fl.ImagePanel()).to_json()))
    with pytest.raises(ValueError, match="version 1"):
        app_layout(out)  # already the app's format


def test_each_panel_of_the_layout_gets_the_schema_it_reads(
    default_log: tuple[Path, SessionResult],
) -> None:
    """What the Foxglove app needs of each panel's topics: the URDF layer loads the
    URDF from a message with a string ``data`` field (std_msgs/String's shape, what
    the app's URDF code reads: ``{ data: string }``) and moves its joints from a
    ``foxglove.JointStates`` topic whose joints are the URDF's; the Log panel reads
    ``foxglove.Log``; the plots read ``foxglove.JointStates``, and one of them
    ``exo_hil.Timing``."""
    log = read_log(default_log[0])
    layout = _layout()
    urdf_joints = _urdf_joints(log.attachments["exo5.urdf"].decode())
    plotted: set[str] = set()
    for panel_id, config in layout["configById"].items():
        kind = panel_id.split("!", 1)[0]
        if kind == "3D":
            (urdf,) = [v for v in config["layers"].values() if v["layerId"] == "foxglove.Urdf"]
            assert (urdf["sourceType"], urdf["controlMode"]) == ("topic", "jointStates")
            schema_name, encoding, _ = log.channels[urdf["topic"]]
            cls = message_class(schema_name, _schema_data(log.path, urdf["topic"]))
            field = cls.DESCRIPTOR.fields_by_name["data"]
            assert field.type == field.TYPE_STRING and encoding == "protobuf"
            ((_, data),) = log.raw(urdf["topic"])
            assert _urdf_joints(cls.FromString(data).data) == urdf_joints
            states = urdf["jointStatesTopic"]
            assert log.channels[states][0] == "foxglove.JointStates"
            assert [j.name for j in JointStates.FromString(log.raw(states)[-1][1]).joints] == (
                urdf_joints
            )
        elif kind == "RosOut":
            assert log.channels[config["topicToRender"]][0] == "foxglove.Log"
        else:
            topics = {series["value"].split(".", 1)[0] for series in config["paths"]}
            schemas = {log.channels[topic][0] for topic in topics}
            assert schemas in ({"foxglove.JointStates"}, {timing_channel.SCHEMA_NAME}), topics
            plotted.update(topics)
    assert timing_channel.TOPIC in plotted
