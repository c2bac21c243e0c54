"""Helpers of the firmware tests: a drive on a fake clock, driven cycle by cycle."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from exo_hil.can.messages import ControlWord, DriveStatus, Message, TorqueSetpoint
from firmware_sim.drive import Drive, DriveSettings

T = 0.001


def settings(**kw: Any) -> DriveSettings:
    """Unit-test settings: no friction, no quantization, ideal encoder."""
    base: dict[str, Any] = {
        "friction_coulomb_nm": 0.0,
        "friction_viscous_nm_s": 0.0,
        "torque_resolution_nm": 0.0,
        "encoder_cpr": 1 << 20,
        "velocity_filter_hz": 0.0,
    }
    base.update(kw)
    return DriveSettings(**base)


@dataclass
class Bench:
    """One drive, its fake clock (k·T) and what it committed to the plant."""

    drive: Drive
    k: int = 0
    q: float = 0.0
    applied: list[float] = field(default_factory=list)
    sent: list[Message] = field(default_factory=list)
    ctr: int = 0

    @property
    def now(self) -> float:
        return self.k * T

    def cmd(self, control: ControlWord, torque: float = 0.0) -> None:
        self.drive.on_command(TorqueSetpoint(self.drive.node, torque, control), self.ctr, self.now)
        self.ctr = (self.ctr + 1) % 256

    def sync(self, q: float | None = None) -> DriveStatus:
        """One lockstep cycle (apply_at sync or receipt as configured)."""
        d = self.drive
        if q is not None:
            self.q = q
        if d.settings.apply_at == "receipt" and self.k > 0:
            self.applied.append(d.commit(0.0))
            d.end_interval()
        d.sample(self.q, self.now)
        d.latch()
        st = d.status()
        if d.settings.apply_at == "sync":
            self.applied.append(d.commit(0.0))
            d.end_interval()
        self.sent += d.outbox
        d.outbox.clear()
        self.k += 1
        return st

    def enable(self, torque: float = 0.0) -> None:
        self.cmd(ControlWord.READY)
        self.cmd(ControlWord.ENABLE, torque)


def bench(node: int = 1, defects: int = 0, **kw: Any) -> Bench:
    """A booted drive on a fake clock."""
    d = Drive(node, settings(**kw), period_s=T, defects=defects)
    d.boot(0.0)
    b = Bench(d)
    b.sent += d.outbox
    d.outbox.clear()
    return b
