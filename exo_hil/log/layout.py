"""The Foxglove layout of a session log, in the format of the Foxglove app's
*Layouts → Import from file…* (the app's own layout export).

A 3D panel shows the exoskeleton: a URDF layer loading ``/robot_description`` and
driven by ``/joint_states`` (joint-states control mode). Per joint, plots show the
desired against the measured velocity, the commanded and applied torque on an axis
spanning the joint's torque limits, and the command's rate (``.@derivative``, in
N·m/s, against its rate limit). A Log panel shows ``/events``, and a plot of
``/timing`` shows each cycle's time, where it went (the statuses read, the control
law, the wait for the slot, the log) and, in realtime, its processor time: a long
cycle reads at a glance as the session's own work or the host's stall.

The panels and their settings are built with foxglove-sdk's layout classes
(``foxglove.layouts``, generated from the app's panel schemas: their keys are the
ones the app reads), then written as the app's file format (:func:`app_layout`):

- ``configById``: panel id → the panel's settings, the id ``Type!name`` (the app's
  ``getPanelIdForType``: the panel type, ``!``, a unique rest), the title under
  ``foxglovePanelTitle`` (the app's ``PANEL_TITLE_CONFIG_KEY``);
- ``layout``: the react-mosaic tree, a panel id or
  ``{"first", "second", "direction", "splitPercentage"}``: a split of n items
  becomes n − 1 nested binary splits;
- ``globalVariables``, ``userNodes``, ``playbackConfig``.

The SDK's own ``Layout.to_json()`` (``{"version": 1, "content": …}``) is the format
of Foxglove's embedded viewer and the SDK playground, not of a layout file: Foxglove's
layouts for *Import from file…* (the SDK repository's
``so101-visualization/foxglove/lerobot_layout_with_tf.json``) are the format above.
``docs/log.md`` lists the sources checked.

The shipped layout, ``foxglove/exo-hil-<config>.json``, is :func:`layout_json` of
that config (``python -m exo_hil.log.layout [CONFIG]`` writes it to stdout).
"""

from __future__ import annotations

import json
import re
import sys
from typing import Any

from exo_hil.config.schema import Config
from exo_hil.log import events as events_channel
from exo_hil.log import joints as joints_channel
from exo_hil.log import robot as robot_channel
from exo_hil.log import timing as timing_channel

_DESIRED, _MEASURED, _APPLIED = "#1f77b4", "#d62728", "#2ca02c"

#: ``/timing``'s plotted fields -> (label, colour): the cycle, its parts in the order
#: they are spent (:data:`exo_hil.log.timing.PARTS`), its processor time
_TIMING_SERIES = {
    "cycle_time_s": ("cycle", "#000000"),
    "read_s": ("read statuses", timing_channel.PART_COLOURS["read"]),
    "control_s": ("control law", timing_channel.PART_COLOURS["control"]),
    "slot_s": ("slot wait", timing_channel.PART_COLOURS["slot"]),
    "log_s": ("log", timing_channel.PART_COLOURS["log"]),
    "cpu_s": ("on the processor", "#d62728"),
}

#: foxglove-sdk's ``panelType`` -> the app's panel type (the part of a panel id before
#: ``!``): the 3D panel is ``3D``, the Log panel keeps its legacy type ``RosOut``
APP_PANEL_TYPES = {"ThreeDee": "3D", "Plot": "Plot", "Log": "RosOut"}

#: the key of a panel's title in its settings (the app's ``PANEL_TITLE_CONFIG_KEY``)
TITLE_KEY = "foxglovePanelTitle"

#: the top-level keys of a layout file, as the app exports one
LAYOUT_KEYS = ("configById", "globalVariables", "userNodes", "playbackConfig", "layout")

#: the Plot panel's settings the app's ``PlotConfig`` requires (not optional there),
#: at the values the app gives a new Plot panel
_PLOT_DEFAULTS: dict[str, Any] = {
    "showLegend": True,
    "legendDisplay": "floating",
    "showPlotValuesInLegend": False,
    "showXAxisLabels": True,
    "showYAxisLabels": True,
    "isSynced": True,
    "xAxisVal": "timestamp",
    "sidebarDimension": 240,
}

#: the Log panel's settings its ``Config`` requires: every level, no search terms
_LOG_DEFAULTS: dict[str, Any] = {"searchTerms": [], "minLogLevel": 1}


def message_paths(cfg: Config) -> list[str]:
    """Every message path the layout of ``cfg`` plots."""
    return [p for joint in _joint_paths(cfg) for p in joint.values()] + _timing_paths()


def _timing_paths() -> list[str]:
    return [f"{timing_channel.TOPIC}.{field}" for field in _TIMING_SERIES]


def _joint_paths(cfg: Config) -> list[dict[str, str]]:
    out = []
    for name in cfg.robot.joints:
        pick = f'.joints[:]{{name=="{name}"}}'
        out.append(
            {
                "desired velocity": f"{joints_channel.TARGETS}{pick}.velocity",
                "measured velocity": f"{joints_channel.STATES}{pick}.velocity",
                "commanded torque": f"{joints_channel.TARGETS}{pick}.effort",
                "applied torque": f"{joints_channel.STATES}{pick}.effort",
                "torque rate": f"{joints_channel.TARGETS}{pick}.effort.@derivative",
            }
        )
    return out


def _series(fl: Any, value: str, label: str, color: str, **style: Any) -> Any:
    """One plotted series: enabled, on the message's log time (every channel's log
    time is the cycle's time: the app's ``receiveTime``)."""
    return fl.PlotSeries(
        value=value,
        label=label,
        color=color,
        enabled=True,
        timestamp_method="receiveTime",
        **style,
    )


def sdk_layout(cfg: Config) -> Any:
    """The layout of ``cfg`` as a ``foxglove.layouts.Layout`` (the SDK's classes)."""
    import foxglove.layouts as fl

    three_d = fl.ThreeDeePanel(
        title="exoskeleton",
        config=fl.ThreeDeeConfig(
            layers={
                "exoskeleton": fl.BaseRendererUrdfLayerSettings(
                    instance_id="exoskeleton",
                    label="exoskeleton",
                    visible=True,
                    order=1,
                    source_type="topic",
                    topic=robot_channel.TOPIC,
                    control_mode="jointStates",
                    joint_states_topic=joints_channel.STATES,
                    display_mode="visual",
                ),
                "grid": fl.BaseRendererGridLayerSettings(
                    instance_id="grid", label="Grid", visible=True, order=2
                ),
            }
        ),
    )
    lim = cfg.limits
    rows = []
    for i, (name, paths) in enumerate(zip(cfg.robot.joints, _joint_paths(cfg), strict=True)):
        u_lim = max(abs(lim.torque_min_nm[i]), lim.torque_max_nm[i])
        du_lim = max(abs(lim.rate_min_nm_s[i]), lim.rate_max_nm_s[i])
        velocity = fl.PlotPanel(
            title=f"{name}: velocity, rad/s",
            config=fl.PlotConfig(
                paths=[
                    _series(fl, paths["desired velocity"], "desired", _DESIRED, line_size=2.5),
                    _series(fl, paths["measured velocity"], "measured", _MEASURED, line_size=1.0),
                ],
                y_axis_label="rad/s",
            ),
        )
        torque = fl.PlotPanel(
            title=f"{name}: torque, N·m (axis: limits ±{u_lim:g})",
            config=fl.PlotConfig(
                paths=[
                    _series(fl, paths["commanded torque"], "commanded", _DESIRED),
                    _series(fl, paths["applied torque"], "applied", _APPLIED),
                ],
                min_y_value=-u_lim,
                max_y_value=u_lim,
                y_axis_label="N·m",
            ),
        )
        rate = fl.PlotPanel(
            title=f"{name}: Δu rate, N·m/s (axis: limits ±{du_lim:g})",
            config=fl.PlotConfig(
                paths=[_series(fl, paths["torque rate"], "dU/dt", _DESIRED)],
                min_y_value=-du_lim,
                max_y_value=du_lim,
                y_axis_label="N·m/s",
            ),
        )
        rows.append(
            fl.SplitItem(
                content=fl.SplitContainer(
                    direction="row",
                    items=[fl.SplitItem(content=p) for p in (velocity, torque, rate)],
                )
            )
        )
    events = fl.LogPanel(
        title="events",
        config=fl.LogConfig(
            topic_to_render=events_channel.TOPIC,
            search_terms=_LOG_DEFAULTS["searchTerms"],
            min_log_level=_LOG_DEFAULTS["minLogLevel"],
        ),
    )
    period_ms = cfg.timing.period_s * 1e3
    timing = fl.PlotPanel(
        title=f"cycle timing, s (period {period_ms:g} ms)",
        config=fl.PlotConfig(
            paths=[
                _series(fl, path, label, color, line_size=2.0 if field == "cycle_time_s" else 1.0)
                for path, (field, (label, color)) in zip(
                    _timing_paths(), _TIMING_SERIES.items(), strict=True
                )
            ],
            min_y_value=0.0,
            y_axis_label="s",
        ),
    )
    left = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(proportion=3, content=three_d),
            fl.SplitItem(content=events),
            fl.SplitItem(content=timing),
        ],
    )
    plots = fl.SplitContainer(direction="column", items=rows)
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=2, content=left),
                fl.SplitItem(proportion=3, content=plots),
            ],
        )
    )


def app_layout(sdk: dict[str, Any]) -> dict[str, Any]:
    """A layout of foxglove-sdk's format (``Layout.to_json()`` parsed) in the format of
    the app's layout files. Split containers and panels only (what this layout uses);
    another container, or a panel type without an app type, is a ``ValueError``."""
    if sdk.get("version") != 1 or "content" not in sdk:
        raise ValueError("layout: expected foxglove-sdk's layout (version 1, content)")
    config_by_id: dict[str, dict[str, Any]] = {}

    def node(content: dict[str, Any]) -> str | dict[str, Any]:
        kind = content.get("type")
        if kind == "panel":
            return panel(content)
        if kind != "split" or not content.get("items"):
            raise ValueError(f"layout: expected a panel or a split of items, got {kind!r}")
        return split(content["direction"], content["items"])

    def split(direction: str, items: list[dict[str, Any]]) -> str | dict[str, Any]:
        first = node(items[0]["content"])
        if len(items) == 1:
            return first
        total = sum(float(item["proportion"]) for item in items)
        return {
            "first": first,
            "second": split(direction, items[1:]),
            "direction": direction,
            "splitPercentage": round(100.0 * float(items[0]["proportion"]) / total, 6),
        }

    def panel(content: dict[str, Any]) -> str:
        kind = APP_PANEL_TYPES.get(content["panelType"])
        if kind is None:
            raise ValueError(
                f"layout: expected a panel of {sorted(APP_PANEL_TYPES)}, "
                f"got {content['panelType']!r}"
            )
        title = str(content.get("title") or kind)
        defaults = _PLOT_DEFAULTS if kind == "Plot" else {}
        config = {**defaults, **content.get("config", {}), TITLE_KEY: title}
        base = f"{kind}!{_slug(title)}"
        panel_id, n = base, 1
        while panel_id in config_by_id:
            n += 1
            panel_id = f"{base}-{n}"
        config_by_id[panel_id] = config
        return panel_id

    tree = node(sdk["content"])
    return {
        "configById": config_by_id,
        "globalVariables": dict(sdk.get("variables") or {}),
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": tree,
    }


def _slug(title: str) -> str:
    """The part of a panel id after ``!``: the title's first words, in [a-z0-9_-]."""
    words = re.sub(r"[^a-z0-9]+", "-", title.split(",")[0].lower()).strip("-")
    return words or "panel"


def layout_json(cfg: Config) -> str:
    """The layout of ``cfg`` as a Foxglove layout file (JSON)."""
    layout = app_layout(json.loads(sdk_layout(cfg).to_json()))
    return json.dumps(layout, indent=1, ensure_ascii=False) + "\n"


def main(argv: list[str]) -> int:
    """Print the layout of the config named in ``argv`` (default example3)."""
    from exo_hil.config import load_config

    cfg = load_config(argv[0] if argv else None, environ={})
    sys.stdout.write(layout_json(cfg))
    return 0


if __name__ == "__main__":  # pragma: no cover - the command line
    raise SystemExit(main(sys.argv[1:]))
