"""The ``exo`` profile: exo-hil's own protocol (``dbc/exo.dbc``), a thin adapter around
:class:`~exo_hil.profiles.exo_master.DriveMaster` and the drive firmware as they are, and
the check that the configured torque limits fit its command frames
(:func:`check_limits_fit`)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import can

from exo_hil.can.busload import BusLoadReport, analyze_schedule
from exo_hil.can.codec import Codec
from exo_hil.can.errors import EncodeError
from exo_hil.can.lint import require_clean
from exo_hil.config.schema import Config
from exo_hil.errors import ConfigRangeError
from exo_hil.profiles import DriveProfile, MasterPort


def check_limits_fit(cfg: Config, codec: Codec) -> None:
    """Refuse a DBC with a lint error, and torque limits that its command frames
    cannot carry: a setpoint outside its signal's range would fail to encode
    mid-session (a safe stop) instead of being refused before the drives are enabled."""
    require_clean(codec.database, codec.source)
    for i, node in enumerate(cfg.robot.node_ids):
        try:
            signal, lo, hi = codec.torque_range(node)
        except EncodeError as err:
            raise ConfigRangeError(f"[robot] node_ids: {err}") from err
        low, high = cfg.limits.torque_min_nm[i], cfg.limits.torque_max_nm[i]
        if low < lo or high > hi:
            raise ConfigRangeError(
                f"[limits] torque_min_nm/torque_max_nm: joint {i + 1} ({cfg.robot.joints[i]})"
                f" allows [{low:g}, {high:g}] N·m, but {signal} of DBC {cfg.bus.dbc}"
                f" carries only [{lo:g}, {hi:g}] N·m"
            )


class ExoProfile(DriveProfile):
    """exo-hil's E2E-protected protocol; the default."""

    name = "exo"
    is_fd = True  # overridden per instance by the DBC

    def __init__(self, cfg: Any) -> None:
        super().__init__(cfg)
        self.codec = Codec.load(cfg.bus.dbc)
        self.is_fd = self.codec.is_fd  # type: ignore[misc]

    def check(self) -> BusLoadReport:
        cfg = self.cfg
        check_limits_fit(cfg, self.codec)
        load = self.schedule(1.0 / cfg.timing.period_s, cfg.robot.node_ids, cfg.bus.load_budget)
        load.check()
        return load

    def schedule(self, rate_hz: float, node_ids: Sequence[int], budget: float) -> BusLoadReport:
        cfg = self.cfg
        return analyze_schedule(
            self.codec,
            node_ids,
            rate_hz,
            bitrate=cfg.bus.bitrate,
            data_bitrate=cfg.bus.data_bitrate,
            budget=budget,
        )

    def attachments(self) -> dict[str, str]:
        return {Path(self.cfg.bus.dbc).name: self.codec.dbc_text}

    def master(
        self,
        bus: can.BusABC,
        *,
        listener: can.Listener | None = None,
        service: Callable[[], object] | None = None,
        key: bytes | None = None,
    ) -> MasterPort:
        from exo_hil.profiles.exo_master import DriveMaster

        return DriveMaster(
            bus,
            self.codec,
            self.cfg.robot.node_ids,
            listener=listener,
            service=service,
            key=key,
            reply_timeout_s=self.cfg.session.param_timeout_s,
        )

    def log_codec(self, attachments: dict[str, bytes]) -> Codec:
        """The codec of the DBC attached to the log (the configured one if none is)."""
        name = Path(self.cfg.bus.dbc).name
        data = attachments.get(name)
        if data is None:
            return self.codec
        return Codec.from_text(data.decode(), source=f"{name} (attached to the log)")
