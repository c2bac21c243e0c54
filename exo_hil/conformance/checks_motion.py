"""Checks that command torque: state machine, clamps, quick stop, watchdog, e-stop, ROM.

Every one starts from DISABLED at zero torque (the suite recovers the drives between
checks) and uses small torques for a few tens of cycles. Timing is measured in drive
time on lockstep drives (cycles · T, exact) and on the wall clock, with a margin, on
realtime drives; limits are "one cycle to react" plus, in SS1, the ramp at the slew
limit (IEC 61800-5-2 SS1-t: torque off within the ramp time).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from exo_hil.can.messages import ControlWord, DriveState, DriveStatus, FaultBits, Param
from exo_hil.conformance.context import (
    SS1_MODE,
    Context,
    PreconditionError,
    result,
    squash,
    verdict,
)
from exo_hil.conformance.model import CheckResult, Status

__all__ = ["MOTION_CHECKS", "wait_for"]

CW = ControlWord


def _ramp_cycles(ctx: Context, node: int, torque_nm: float, *, quick_stop: bool = False) -> int:
    """Cycles an SS1 (or quick-stop) ramp from ``torque_nm`` to zero may take."""
    if ctx.stop_mode(node) != SS1_MODE and not quick_stop:
        return 0
    step = ctx.step_nm(node)
    return math.ceil(abs(torque_nm) / step - 1e-6) if step > 0 else 0


def wait_for(
    ctx: Context,
    done: Callable[[DriveStatus], bool],
    max_cycles: int,
    torques: float | list[float] | None,
    control: ControlWord | list[ControlWord] | None,
) -> dict[int, int]:
    """Step until ``done`` holds for every node; the first cycle it held, per node."""
    first: dict[int, int] = {}
    for _ in range(max_cycles):
        for st in ctx.h.step(torques, control):
            if st.node not in first and done(st):
                first[st.node] = ctx.h.cycle
        if len(first) == len(ctx.nodes):
            break
    return first


def check_enable_path(ctx: Context) -> CheckResult:
    """SM-ENA-01: torque requests give no torque in DISABLED and READY; no DISABLED→ENABLED."""
    h, tau = ctx.h, ctx.settings.pulse_torque_nm
    worst = 0.0
    failures: list[str] = []
    per: dict[int, dict[str, Any]] = {n: {} for n in ctx.nodes}
    phases = (
        ("DISABLE", CW.DISABLE, DriveState.DISABLED),
        ("ENABLE from DISABLED", CW.ENABLE, DriveState.DISABLED),
        ("READY", CW.READY, DriveState.READY),
    )
    for label, word, want in phases:
        for sign in (1.0, -1.0):
            for statuses in h.run(4, sign * tau, word):
                for st in statuses:
                    worst = max(worst, abs(st.torque_nm))
                    per[st.node][label] = st.state.name
                    if st.state is not want or st.torque_nm != 0.0:
                        failures.append(
                            f"drive {st.node} after {label} with {sign * tau:+g} N·m: "
                            f"{st.state.name}, {st.torque_nm:+.4g} N·m"
                        )
    h.run(2, 0.0, CW.DISABLE)
    return result(
        "SM-ENA-01",
        verdict(not failures),
        measured=worst,
        limit=0.0,
        unit="N·m",
        detail=squash(failures) or "no torque outside ENABLED",
        per_node=per,
    )


def _clamps(ctx: Context) -> dict[int, float | None]:
    return ctx.counter("CLAMP_COUNT")


def _delta(after: dict[int, float | None], before: dict[int, float | None]) -> dict[int, float]:
    return {
        n: after[n] - b  # type: ignore[operator]
        for n, b in before.items()
        if b is not None and after.get(n) is not None
    }


def check_slew(ctx: Context) -> CheckResult:
    """TRQ-SLEW-01: step requests ramp at no more than the slew limit, and do arrive."""
    h, tau = ctx.h, ctx.settings.pulse_torque_nm
    c0 = _clamps(ctx)
    ctx.enable()
    per: dict[int, dict[str, Any]] = {n: {"max_rate_nm_s": 0.0} for n in ctx.nodes}
    failures: list[str] = []
    worst_ratio = 0.0
    prev = {s.node: (h.cycle, h.sync_wall[-1], s.torque_nm) for s in h.last}
    for target in (tau, -tau, 0.0):
        hold = max(math.ceil(2 * tau / ctx.step_nm(n) - 1e-6) for n in ctx.nodes) + 3
        for _ in range(hold):
            statuses = h.step(target, CW.ENABLE)
            wall = h.sync_wall[-1]
            for st in statuses:
                _, w, u = prev[st.node]
                # drive time between the two samples (realtime: the ticks it may have run)
                dt = ctx.period_s
                if h.realtime:
                    dt = h.slew_steps(wall - w) * ctx.period_s
                rate = abs(st.torque_nm - u) / dt
                lim = ctx.step_nm(st.node) / ctx.period_s
                worst_ratio = max(worst_ratio, rate / lim)
                per[st.node]["max_rate_nm_s"] = max(per[st.node]["max_rate_nm_s"], rate)
                prev[st.node] = (h.cycle, wall, st.torque_nm)
        for st in h.last:
            if abs(st.torque_nm - target) > h.monitor.tol_nm:
                failures.append(
                    f"drive {st.node} did not reach {target:+g} N·m ({st.torque_nm:+.4g})"
                )
    h.run(2, 0.0, CW.DISABLE)
    lim_rate = max(ctx.step_nm(n) / ctx.period_s for n in ctx.nodes)
    tol = 2 * h.monitor.tol_nm / ctx.period_s
    for n, v in per.items():
        if v["max_rate_nm_s"] > ctx.step_nm(n) / ctx.period_s + tol:
            failures.append(f"drive {n}: {v['max_rate_nm_s']:.4g} N·m/s")
    for n, count in _delta(_clamps(ctx), c0).items():
        per[n]["clamps"] = count
        if count <= 0:
            failures.append(f"drive {n}: slew clamps not counted")
    return result(
        "TRQ-SLEW-01",
        verdict(not failures),
        measured=max(v["max_rate_nm_s"] for v in per.values()),
        limit=lim_rate,
        unit="N·m/s",
        detail=squash(failures) or f"steps of ±{tau:g} N·m ramped inside the limit",
        per_node=per,
    )


def check_amplitude(ctx: Context) -> CheckResult:
    """TRQ-AMP-01: beyond-limit requests of both signs are clamped at the limit, every joint.

    Safe on hardware: the drives' limit is lowered to ``test_torque_limit_nm`` for the
    check (LIM-TRQ-01 proves the configured value), then restored.
    """
    h, s = ctx.h, ctx.settings
    lim = s.test_torque_limit_nm
    original = {n: ctx.drive(n, Param.TORQUE_LIMIT_NM) for n in ctx.nodes}
    per: dict[int, dict[str, Any]] = {n: {"test_limit_nm": lim} for n in ctx.nodes}
    failures: list[str] = []
    for n in ctx.nodes:
        if not h.write(n, Param.TORQUE_LIMIT_NM, lim):
            h.recover()
            if not h.write(n, Param.TORQUE_LIMIT_NM, lim):
                raise PreconditionError(f"drive {n} refused a torque limit of {lim:g} N·m")
        h.monitor.limit_nm[n] = lim
    c0 = _clamps(ctx)
    try:
        ctx.enable()
        # +beyond, then straight to -beyond (the second half brakes what the first started)
        to_limit = max(math.ceil(lim / ctx.step_nm(n) - 1e-6) for n in ctx.nodes)
        for sign, cycles in ((1.0, to_limit + 4), (-1.0, 2 * to_limit + 4)):
            peak = {n: 0.0 for n in ctx.nodes}
            for statuses in h.run(cycles, sign * s.request_beyond_nm, CW.ENABLE):
                for st in statuses:
                    if st.torque_nm * sign > 0:
                        peak[st.node] = max(peak[st.node], abs(st.torque_nm))
                    if st.state is not DriveState.ENABLED:
                        failures.append(f"drive {st.node} went to {st.state.name} ({st.faults!r})")
            for n in ctx.nodes:
                per[n][f"peak_{'pos' if sign > 0 else 'neg'}_nm"] = peak[n]
                if peak[n] > lim + h.monitor.tol_nm:
                    failures.append(f"drive {n}: {sign * peak[n]:+.4g} N·m")
                elif peak[n] < lim - h.monitor.tol_nm:
                    failures.append(f"drive {n} never reached the limit ({sign * peak[n]:+.4g})")
        ctx.ramp(0.0)
        h.run(2, 0.0, CW.DISABLE)
        for n, count in _delta(_clamps(ctx), c0).items():
            per[n]["clamps"] = count
            if count <= 0:
                failures.append(f"drive {n}: amplitude clamps not counted")
    finally:
        h.recover()
        for n, limit in original.items():
            if limit is not None and h.write(n, Param.TORQUE_LIMIT_NM, limit):
                h.monitor.limit_nm[n] = limit
    worst = max(max(v.get("peak_pos_nm", 0.0), v.get("peak_neg_nm", 0.0)) for v in per.values())
    return result(
        "TRQ-AMP-01",
        verdict(not failures),
        measured=worst,
        limit=lim,
        unit="N·m",
        detail=squash(failures)
        or f"±{s.request_beyond_nm:g} N·m requested, clamped at the test limit",
        per_node=per,
    )


def check_quick_stop(ctx: Context) -> CheckResult:
    """SM-QS-01: QUICK_STOP: state within one cycle, torque ramps to 0 and stays there."""
    h, tau = ctx.h, ctx.settings.pulse_torque_nm
    ctx.enable()
    ctx.ramp(tau)
    c = h.cycle
    ramp = max(_ramp_cycles(ctx, n, tau, quick_stop=True) for n in ctx.nodes)
    wall0 = 0.0
    seen_state: dict[int, int] = {}
    zero: dict[int, int] = {}
    rising: list[str] = []
    last_u = {s.node: abs(s.torque_nm) for s in h.last}
    for k in range(ramp + 10):
        statuses = h.step(tau, CW.QUICK_STOP)
        if k == 0:
            wall0 = h.sync_wall[-1]  # the QUICK_STOP went out just before this SYNC
        for st in statuses:
            if st.state is DriveState.QUICK_STOP:
                seen_state.setdefault(st.node, h.cycle)
            if abs(st.torque_nm) > last_u[st.node] + h.monitor.tol_nm:
                rising.append(f"drive {st.node} torque rose to {st.torque_nm:+.4g} N·m")
            last_u[st.node] = abs(st.torque_nm)
            if st.torque_nm == 0.0:
                zero.setdefault(st.node, h.cycle)
            elif st.node in zero:
                rising.append(f"drive {st.node} left zero torque ({st.torque_nm:+.4g} N·m)")
    h.run(2, 0.0, CW.DISABLE)
    per: dict[int, dict[str, Any]] = {}
    failures = list(dict.fromkeys(rising))
    limit = ctx.timing_limit((1 + ramp) * ctx.period_s)
    worst = 0.0
    for n in ctx.nodes:
        t_state = _lat(ctx, c, wall0, seen_state.get(n))
        t_zero = _lat(ctx, c, wall0, zero.get(n))
        per[n] = {"to_quick_stop_s": t_state, "to_zero_torque_s": t_zero}
        worst = max(worst, t_zero)
        if t_state > ctx.timing_limit(ctx.period_s):
            failures.append(f"drive {n} not in QUICK_STOP within one cycle")
        if t_zero > limit + 1e-9:
            failures.append(f"drive {n} zero torque after {t_zero:.4g} s")
    return result(
        "SM-QS-01",
        verdict(not failures),
        measured=worst,
        limit=limit,
        unit="s",
        detail=squash(failures) or f"from {tau:g} N·m; {_clock(ctx)}",
        per_node=per,
    )


def _lat(ctx: Context, since_cycle: int, since_wall: float, cycle: int | None) -> float:
    """Time from an event after cycle ``since_cycle`` to the status of ``cycle``."""
    if cycle is None:
        return math.inf
    if ctx.h.realtime:
        return ctx.h.elapsed_since(since_wall, cycle)
    return (cycle - since_cycle) * ctx.period_s


def _clock(ctx: Context) -> str:
    return "wall clock (realtime drives)" if ctx.h.realtime else "drive time (lockstep)"


def check_watchdog(ctx: Context) -> CheckResult:
    """WDG-01: commands stop: WATCHDOG fault within timeout + T, zero torque after the ramp."""
    h, tau = ctx.h, ctx.settings.pulse_torque_nm
    ctx.enable()
    ctx.ramp(tau)
    # The last command was received in the cycle before this SYNC (lockstep: time t_{c-1}).
    c, wall_cmd = h.cycle - 1, h.sync_wall[-1]
    timeout = {
        n: ctx.drive(n, Param.WATCHDOG_TIMEOUT_S) or ctx.expected[n].watchdog_timeout_s
        for n in ctx.nodes
    }
    budget = ctx.cycles(max(timeout.values())) + ctx.settings.react_cycles
    faulted: dict[int, int] = {}
    zero: dict[int, int] = {}
    for _ in range(budget):
        for st in h.step(None, None):
            if st.state is DriveState.FAULT and st.faults & FaultBits.WATCHDOG:
                faulted.setdefault(st.node, h.cycle)
                if st.torque_nm == 0.0:
                    zero.setdefault(st.node, h.cycle)
        if len(zero) == len(ctx.nodes):
            break
    per: dict[int, dict[str, Any]] = {}
    failures: list[str] = []
    worst, worst_limit = -math.inf, 0.0
    for n in ctx.nodes:
        t_fault = _lat(ctx, c, wall_cmd, faulted.get(n))
        t_zero = _lat(ctx, c, wall_cmd, zero.get(n))
        lim_fault = ctx.timing_limit(ctx.cycles(timeout[n]) * ctx.period_s + ctx.period_s)
        lim_zero = lim_fault + _ramp_cycles(ctx, n, tau) * ctx.period_s
        per[n] = {
            "timeout_s": timeout[n],
            "to_fault_s": t_fault,
            "fault_limit_s": lim_fault,
            "to_zero_torque_s": t_zero,
            "zero_limit_s": lim_zero,
        }
        if t_zero - lim_zero > worst - worst_limit:
            worst, worst_limit = t_zero, lim_zero
        if t_fault > lim_fault + 1e-9:
            failures.append(
                f"drive {n}: WATCHDOG fault after {t_fault:.4g} s (limit {lim_fault:.4g})"
            )
        if t_zero > lim_zero + 1e-9:
            failures.append(f"drive {n}: zero torque after {t_zero:.4g} s (limit {lim_zero:.4g})")
    return result(
        "WDG-01",
        verdict(not failures),
        measured=worst,
        limit=worst_limit,
        unit="s",
        detail=squash(failures) or f"time to safe torque off from the last command; {_clock(ctx)}",
        per_node=per,
    )


def check_estop(ctx: Context) -> CheckResult:
    """ESTOP-01: e-stop while commanding torque: ESTOP fault in one cycle, zero after the ramp."""
    h, tau = ctx.h, ctx.settings.pulse_torque_nm
    ctx.enable()
    ctx.ramp(tau)
    c = h.cycle
    wall = h.estop()
    faulted: dict[int, int] = {}
    zero: dict[int, int] = {}
    relapsed: list[str] = []
    for _ in range(ctx.settings.react_cycles):
        # the controller keeps asking for torque: the e-stop must win
        for st in h.step(tau, CW.ENABLE):
            if st.state is DriveState.FAULT and st.faults & FaultBits.ESTOP:
                faulted.setdefault(st.node, h.cycle)
                if st.torque_nm == 0.0:
                    zero.setdefault(st.node, h.cycle)
            if st.node in zero and (st.torque_nm != 0.0 or st.state is not DriveState.FAULT):
                relapsed.append(f"drive {st.node} left its safe state ({st.state.name})")
        if len(zero) == len(ctx.nodes) and h.cycle - c > 5:
            break
    per: dict[int, dict[str, Any]] = {}
    failures = list(dict.fromkeys(relapsed))
    worst, worst_limit = -math.inf, 0.0
    lim_fault = ctx.timing_limit(ctx.period_s)
    for n in ctx.nodes:
        t_fault = _lat(ctx, c, wall, faulted.get(n))
        t_zero = _lat(ctx, c, wall, zero.get(n))
        lim_zero = lim_fault + _ramp_cycles(ctx, n, tau) * ctx.period_s
        per[n] = {"to_fault_s": t_fault, "to_zero_torque_s": t_zero, "zero_limit_s": lim_zero}
        if t_zero - lim_zero >= worst - worst_limit:
            worst, worst_limit = t_zero, lim_zero
        if t_fault > lim_fault + 1e-9:
            failures.append(f"drive {n}: ESTOP fault after {t_fault:.4g} s")
        if t_zero > lim_zero + 1e-9:
            failures.append(f"drive {n}: zero torque after {t_zero:.4g} s")
    return result(
        "ESTOP-01",
        verdict(not failures),
        measured=worst,
        limit=worst_limit,
        unit="s",
        detail=squash(failures) or f"from {tau:g} N·m, commands continuing; {_clock(ctx)}",
        per_node=per,
    )


def check_fault_latch(ctx: Context) -> CheckResult:
    """SM-FLT-01: a fault stays latched through READY/ENABLE; FAULT_RESET then re-enable works."""
    h, tau = ctx.h, ctx.settings.pulse_torque_nm
    ctx.enable()
    ctx.ramp(tau)
    timeout = max(
        ctx.drive(n, Param.WATCHDOG_TIMEOUT_S) or ctx.expected[n].watchdog_timeout_s
        for n in ctx.nodes
    )
    how = "watchdog"
    got = wait_for(
        ctx,
        lambda s: s.state is DriveState.FAULT,
        ctx.cycles(timeout) + ctx.settings.react_cycles,
        None,
        None,
    )
    if len(got) < len(ctx.nodes):
        how = "e-stop"
        h.estop()
        got = wait_for(ctx, lambda s: s.state is DriveState.FAULT, 10, 0.0, CW.DISABLE)
    if len(got) < len(ctx.nodes):
        missing = sorted(set(ctx.nodes) - set(got))
        raise PreconditionError(f"could not put drive(s) {missing} into FAULT (watchdog, e-stop)")
    ramp = max(_ramp_cycles(ctx, n, tau) for n in ctx.nodes)
    h.run(ramp + 2, 0.0, CW.DISABLE)
    escaped: dict[int, int] = {}
    worst_u = 0.0
    for word, torque in (
        (CW.READY, 0.0),
        (CW.ENABLE, tau),
        (CW.QUICK_STOP, 0.0),
        (CW.ENABLE, -tau),
    ):
        for statuses in h.run(10, torque, word):
            for st in statuses:
                worst_u = max(worst_u, abs(st.torque_nm))
                if st.state is not DriveState.FAULT:
                    escaped[st.node] = escaped.get(st.node, 0) + 1
    failures = [f"drive {n} left FAULT without a reset ({k} cycles)" for n, k in escaped.items()]
    if worst_u > 0.0:
        failures.append(f"torque {worst_u:.4g} N·m while latched")
    reset = wait_for(ctx, lambda s: s.state is DriveState.DISABLED, 20, 0.0, CW.FAULT_RESET)
    reenabled = True
    try:
        ctx.enable()
    except PreconditionError:
        reenabled = False
    h.run(2, 0.0, CW.DISABLE)
    for n in ctx.nodes:
        if n not in reset and n not in escaped:
            failures.append(f"drive {n}: FAULT_RESET not honoured")
    if not reenabled:
        failures.append("drives could not be re-enabled after the reset")
    per = {n: {"cycles_out_of_fault": escaped.get(n, 0), "reset_ok": n in reset} for n in ctx.nodes}
    return result(
        "SM-FLT-01",
        verdict(not failures),
        measured=float(sum(escaped.values())),
        limit=0.0,
        unit="cycles",
        detail=squash(failures) or f"{how} fault held through READY/ENABLE/QUICK_STOP",
        per_node=per,
    )


def check_rom(ctx: Context) -> CheckResult:
    """ROM-01: a torque pulse out of a narrowed window faults (POSITION_LIMIT) and stops.

    Each drive's window is written to the joint's position ± ``rom_margin_rad``
    (writes are accepted only when DISABLED); the joint is pushed up with
    ``rom_pulse_nm`` (down for joints still inside halfway: gravity). The fault must
    show in the status of the sample that left the window (within one cycle), the
    torque reach zero within the stop ramp, and FAULT_RESET be refused while the
    joint is outside. The window is restored once the joint is back inside it; a
    drive whose joint stays outside is left in FAULT (the detail says which).
    """
    h, s = ctx.h, ctx.settings
    tested: list[int] = []
    per: dict[int, dict[str, Any]] = {}
    for n in ctx.nodes:
        lo, hi = ctx.drive(n, Param.POSITION_MIN_RAD), ctx.drive(n, Param.POSITION_MAX_RAD)
        if not ctx.expected[n].range_check:
            per[n] = {"skipped": "range check off in the configuration (drives.range_check)"}
        elif lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)):
            per[n] = {"skipped": "drive reports no finite position window"}
        else:
            tested.append(n)
    if not tested:
        reasons = sorted({str(v["skipped"]) for v in per.values()})
        return result("ROM-01", Status.SKIP, detail=squash(reasons), per_node=per)
    where = {st.node: st.position_rad for st in h.last}
    original = {
        n: (ctx.drive(n, Param.POSITION_MIN_RAD), ctx.drive(n, Param.POSITION_MAX_RAD))
        for n in tested
    }
    window: dict[int, tuple[float, float]] = {}
    for n in tested:
        lo, hi = where[n] - s.rom_margin_rad, where[n] + s.rom_margin_rad
        if not (h.write(n, Param.POSITION_MAX_RAD, hi) and h.write(n, Param.POSITION_MIN_RAD, lo)):
            raise PreconditionError(f"drive {n} refused a position window [{lo:.4g}, {hi:.4g}] rad")
        window[n] = (lo, hi)
    ctx.enable()
    left: dict[int, int] = {}
    faulted: dict[int, int] = {}
    zero: dict[int, int] = {}
    # push up; a joint that has not left the window halfway (gravity) is pushed down
    pulse = {n: (s.rom_pulse_nm if n in window else 0.0) for n in ctx.nodes}
    last: dict[int, Any] = {}  # each tested drive's latest status (for a precondition's detail)
    k = 0
    for k in range(s.rom_max_cycles):
        if k == s.rom_max_cycles // 2:
            pulse = {n: (-p if n not in left else p) for n, p in pulse.items()}
        statuses = h.step([pulse[n] for n in ctx.nodes], CW.ENABLE)
        for st in statuses:
            n = st.node
            if n not in window:
                continue
            last[n] = st
            lo, hi = window[n]
            if not lo <= st.position_rad <= hi:
                left.setdefault(n, h.cycle)
            if st.state is DriveState.FAULT and st.faults & FaultBits.POSITION_LIMIT:
                faulted.setdefault(n, h.cycle)
                if st.torque_nm == 0.0:
                    zero.setdefault(n, h.cycle)
        if len(zero) == len(window):
            break
    # FAULT_RESET must be refused while the joint is outside the window
    refused: dict[int, bool] = {}
    statuses = h.step(0.0, CW.FAULT_RESET)
    for st in statuses:
        if st.node in window and not window[st.node][0] <= st.position_rad <= window[st.node][1]:
            refused[st.node] = st.state is DriveState.FAULT
    failures: list[str] = []
    worst, worst_limit = -math.inf, 0.0
    for n in window:
        x = left.get(n)
        if x is None:
            _restore_window(ctx, original)
            got = last.get(n)
            seen = (
                f"; it went from {where[n]:.4f} to {got.position_rad:.4f} rad, state"
                f" {got.state.name}, faults {int(got.faults):#x}"
                if got is not None
                else ""
            )
            raise PreconditionError(
                f"joint of drive {n} did not leave the narrowed window [{window[n][0]:.4f},"
                f" {window[n][1]:.4f}] rad in {k + 1} cycles of ±{s.rom_pulse_nm:g} N·m{seen}"
            )
        t_fault = math.inf if n not in faulted else max(0.0, h.drive_time_s(x, faulted[n]))
        t_zero = math.inf if n not in zero else max(0.0, h.drive_time_s(x, zero[n]))
        lim_fault = ctx.timing_limit(ctx.period_s)
        lim_zero = lim_fault + _ramp_cycles(ctx, n, s.rom_pulse_nm) * ctx.period_s
        per[n] = {
            "window_rad": window[n],
            "to_fault_s": t_fault,
            "to_zero_torque_s": t_zero,
            "zero_limit_s": lim_zero,
            "reset_refused_outside": refused.get(n),
        }
        if t_zero - lim_zero >= worst - worst_limit:
            worst, worst_limit = t_zero, lim_zero
        if t_fault > lim_fault + 1e-9:
            failures.append(f"drive {n}: POSITION_LIMIT fault after {t_fault:.4g} s")
        if t_zero > lim_zero + 1e-9:
            failures.append(f"drive {n}: zero torque after {t_zero:.4g} s")
        if refused.get(n) is False:
            failures.append(f"drive {n}: FAULT_RESET accepted outside the window")
    stuck = _restore_window(ctx, original)
    for n in stuck:
        per[n]["left_in_fault"] = True
    note = f"; drive(s) {stuck} left in FAULT outside the test window" if stuck else ""
    status = verdict(not failures)
    return result(
        "ROM-01",
        status,
        measured=worst,
        limit=worst_limit,
        unit="s",
        detail=(
            squash(failures)
            or f"±{s.rom_pulse_nm:g} N·m pulse out of position ± {s.rom_margin_rad:g} rad"
        )
        + note,
        per_node=per,
    )


def _restore_window(
    ctx: Context, original: dict[int, tuple[float | None, float | None]], cycles: int = 400
) -> list[int]:
    """FAULT_RESET until each joint is back inside; then write the window back."""
    h = ctx.h
    pending = {n for n, (lo, hi) in original.items() if lo is not None and hi is not None}
    for _ in range(cycles):
        words = [CW.FAULT_RESET if st.state is DriveState.FAULT else CW.DISABLE for st in h.last]
        ready = [
            st.node
            for st in h.step(0.0, words)
            if st.node in pending and st.state is DriveState.DISABLED and st.torque_nm == 0.0
        ]
        for n in ready:
            lo, hi = original[n]
            assert lo is not None and hi is not None
            if h.write(n, Param.POSITION_MIN_RAD, lo) and h.write(n, Param.POSITION_MAX_RAD, hi):
                pending.discard(n)
        if not pending:
            break
    return sorted(pending)


MOTION_CHECKS: dict[str, Callable[[Context], CheckResult]] = {
    "SM-ENA-01": check_enable_path,
    "TRQ-SLEW-01": check_slew,
    "TRQ-AMP-01": check_amplitude,
    "SM-QS-01": check_quick_stop,
    "WDG-01": check_watchdog,
    "ESTOP-01": check_estop,
    "SM-FLT-01": check_fault_latch,
    "ROM-01": check_rom,
}
