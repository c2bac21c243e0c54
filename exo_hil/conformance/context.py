"""What the checks share: the harness, the configured expectations, test settings."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

from exo_hil.can.messages import DriveState, DriveStatus, Param
from exo_hil.config.fields import joint_values
from exo_hil.config.limits import per_sample
from exo_hil.config.schema import Config
from exo_hil.conformance.harness import Harness
from exo_hil.conformance.model import CheckResult, Status, check_spec

__all__ = [
    "Context",
    "Expected",
    "PreconditionError",
    "SuiteSettings",
    "expectations",
    "result",
    "squash",
    "verdict",
]

SS1_MODE = 1


@dataclass(frozen=True)
class Expected:
    """One drive's settings as the configuration says they must be."""

    torque_limit_nm: float
    rate_limit_nm_s: float
    watchdog_timeout_s: float
    stop_mode: int  #: 0 STO, 1 SS1
    heartbeat_period_s: float
    position_min_rad: float
    position_max_rad: float
    velocity_limit_rad_s: float
    range_check: bool
    e2e_error_burst: int
    controller_torque_nm: float  #: the session's limit (|u| <= U_max), drives must be as tight
    controller_rate_nm_s: float


def expectations(cfg: Config, nodes: tuple[int, ...]) -> dict[int, Expected]:
    """Per node, the drive settings ``cfg`` requires (nodes not in the config use joint 1's)."""
    d, lim = cfg.drives, cfg.limits
    n = cfg.robot.n
    range_check = d.range_check == "on" or (
        d.range_check == "auto" and cfg.plant.model == "realistic"
    )
    out: dict[int, Expected] = {}
    ids = list(cfg.robot.node_ids)
    for node in nodes:
        i = ids.index(node) if node in ids else 0

        def pj(values: tuple[float, ...], i: int = i) -> float:
            return float(joint_values(values, n)[i])

        out[node] = Expected(
            torque_limit_nm=pj(d.torque_limit_nm),
            rate_limit_nm_s=pj(d.rate_limit_nm_s),
            watchdog_timeout_s=d.watchdog_timeout_s,
            stop_mode=SS1_MODE if d.stop_mode == "ss1" else 0,
            heartbeat_period_s=d.heartbeat_period_s,
            position_min_rad=pj(d.position_min_rad),
            position_max_rad=pj(d.position_max_rad),
            velocity_limit_rad_s=pj(d.velocity_limit_rad_s),
            range_check=range_check,
            e2e_error_burst=d.e2e_error_burst,
            controller_torque_nm=max(abs(pj(lim.torque_min_nm)), pj(lim.torque_max_nm)),
            controller_rate_nm_s=max(abs(pj(lim.rate_min_nm_s)), pj(lim.rate_max_nm_s)),
        )
    return out


@dataclass(frozen=True)
class SuiteSettings:
    """How hard the suite pushes: small torques and short pulses, safe on hardware."""

    pulse_torque_nm: float = 0.1  #: the torque held while probing (watchdog, e-stop, E2E)
    test_torque_limit_nm: float = 0.12  #: the amplitude limit written for TRQ-AMP-01
    request_beyond_nm: float = 0.3  #: what TRQ-AMP-01 asks for (beyond the test limit)
    rom_margin_rad: float = 0.01  #: ROM-01 narrows the window to position + this
    rom_pulse_nm: float = 0.3  #: ROM-01's torque toward the narrowed limit
    #: ROM-01 gives up after this many cycles of pulse (up, then down from halfway).
    #: The 8-DOF arm's shoulder elevation, balanced by the arm support, takes ≈ 280
    #: cycles of the downward pulse to leave its window: 800 left it too little room
    #: (one CI run under load saw it stay inside for 800).
    rom_max_cycles: int = 1600
    react_cycles: int = 60  #: cycles to wait for a reaction before calling it "never"
    realtime_margin_s: float = 0.010  #: added to every timing limit on wall-clock drives


@dataclass
class Context:
    """The harness, the expectations, the settings and the drive values read so far."""

    h: Harness
    expected: dict[int, Expected]
    settings: SuiteSettings = field(default_factory=SuiteSettings)
    config_name: str = ""
    _values: dict[tuple[int, Param], float | None] = field(default_factory=dict)

    @property
    def nodes(self) -> tuple[int, ...]:
        """The drives under test."""
        return self.h.nodes

    @property
    def period_s(self) -> float:
        """SYNC period T."""
        return self.h.period_s

    def drive(self, node: int, param: Param, *, fresh: bool = False) -> float | None:
        """A drive parameter (cached; None if the drive does not know it)."""
        key = (node, param)
        if fresh or key not in self._values:
            self._values[key] = self.h.read(node, param)
        return self._values[key]

    def counter(self, param_name: str) -> dict[int, float | None]:
        """A read-only counter parameter of every node, if this protocol version has it."""
        param = getattr(Param, param_name, None)
        if param is None:
            return {n: None for n in self.nodes}
        return {n: self.h.read(n, param) for n in self.nodes}

    def step_nm(self, node: int) -> float:
        """The slew step per cycle the drive must keep: rate limit · T (drive's or config's)."""
        rate = self.drive(node, Param.RATE_LIMIT_NM_S)
        if rate is None:
            rate = self.expected[node].rate_limit_nm_s
        return per_sample(rate, self.period_s)

    def stop_mode(self, node: int) -> int:
        """The drive's stop mode (read back; the configuration's if unreadable)."""
        v = self.drive(node, Param.STOP_MODE)
        return int(v) if v is not None else self.expected[node].stop_mode

    def cycles(self, seconds: float) -> int:
        """Whole cycles in ``seconds`` (float32 read-backs rounded sensibly)."""
        return math.ceil(seconds / self.period_s - 1e-4)

    def timing_limit(self, seconds: float) -> float:
        """A timing limit with the wall-clock margin on realtime drives."""
        return seconds + (self.settings.realtime_margin_s if self.h.realtime else 0.0)

    def enable(self, torque_nm: float = 0.0) -> list[DriveStatus]:
        """READY then ENABLE every drive (zero torque); raises if a drive does not follow."""
        from exo_hil.can.messages import ControlWord

        for word, want in (
            (ControlWord.READY, DriveState.READY),
            (ControlWord.ENABLE, DriveState.ENABLED),
        ):
            for _ in range(20):
                st = self.h.step(0.0, word)
                if all(s.state is want for s in st):
                    break
            else:
                bad = {s.node: s.state.name for s in self.h.last if s.state is not want}
                raise PreconditionError(f"drives did not reach {want.name}: {bad}")
        return self.h.last

    def ramp(self, target_nm: float | list[float], cycles: int | None = None) -> list[DriveStatus]:
        """Ramp every drive to ``target_nm`` inside the slew limit (ENABLE), then hold 2 cycles."""
        from exo_hil.can.messages import ControlWord

        targets = target_nm if isinstance(target_nm, list) else [target_nm] * len(self.nodes)
        start = {s.node: s.torque_nm for s in self.h.last}
        steps = [self.step_nm(n) for n in self.nodes]
        n_cycles = cycles or max(
            math.ceil(abs(t - start.get(n, 0.0)) / s) if s > 0 else 1
            for n, t, s in zip(self.nodes, targets, steps, strict=True)
        )
        for k in range(1, n_cycles + 1):
            cmd = [
                start.get(n, 0.0) + (t - start.get(n, 0.0)) * k / n_cycles
                for n, t in zip(self.nodes, targets, strict=True)
            ]
            self.h.step(cmd, ControlWord.ENABLE)
        self.h.run(2, targets, ControlWord.ENABLE)
        return self.h.last

    def settle(self, speed_rad_s: float = 0.3, max_cycles: int = 400) -> None:
        """Brake joints left moving by a check: a small velocity damper, then DISABLE.

        u = −pulse · clip(v / 1 rad/s, ±1) per joint (never above the pulse torque).
        """
        from exo_hil.can.messages import ControlWord

        h = self.h
        if all(abs(s.velocity_rad_s) < speed_rad_s for s in h.last):
            return
        if h.recover():
            return
        try:
            self.enable()
        except PreconditionError:
            return
        tau = self.settings.pulse_torque_nm
        for _ in range(max_cycles):
            v = {s.node: s.velocity_rad_s for s in h.last}
            if all(abs(x) < speed_rad_s / 3 for x in v.values()):
                break
            cmd = [-tau * max(-1.0, min(1.0, v.get(n, 0.0))) for n in self.nodes]
            h.step(cmd, ControlWord.ENABLE)
        self.ramp(0.0)
        h.run(2, 0.0, ControlWord.DISABLE)


class PreconditionError(Exception):
    """A check could not set up its starting point (reported as ERROR)."""


def result(
    check_id: str,
    status: Status,
    *,
    measured: float | None = None,
    limit: float | None = None,
    unit: str = "",
    detail: str = "",
    per_node: dict[int, dict[str, Any]] | None = None,
) -> CheckResult:
    """A :class:`CheckResult` for ``check_id`` with the catalogue's function and title."""
    spec = check_spec(check_id)
    return CheckResult(
        id=spec.id,
        function=spec.function,
        title=spec.title,
        status=status,
        measured=measured,
        limit=limit,
        unit=unit,
        detail=detail,
        per_node=per_node or {},
    )


_DRIVE = re.compile(r"^drive (\d+)(\b.*)$")


def squash(messages: list[str], limit: int = 6) -> str:
    """Join failure messages, merging "drive N <same text>" into "drives 1, 2: <text>"."""
    groups: dict[str, list[str]] = {}
    for m in messages:
        match = _DRIVE.match(m)
        key, node = (match.group(2), match.group(1)) if match else (m, "")
        nodes = groups.setdefault(key, [])
        if node and node not in nodes:
            nodes.append(node)
    parts = []
    for text, nodes in groups.items():
        if not nodes:
            parts.append(text)
        else:
            who = f"drive {nodes[0]}" if len(nodes) == 1 else f"drives {', '.join(nodes)}"
            parts.append(who + text)
    more = f"; … ({len(parts) - limit} more)" if len(parts) > limit else ""
    return "; ".join(parts[:limit]) + more


def verdict(ok: bool) -> Status:
    """PASS or FAIL."""
    return Status.PASS if ok else Status.FAIL
