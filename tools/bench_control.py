"""Benchmark of the control library: per-step time and Hildreth's accuracy.

Prints tables (not a test; nothing here asserts a time). For n = 3 and n = 5 and
each backend (clip/auto, hildreth, piqp), with and without the patient-safety
envelope, the FFDL-MFACC step runs in closed loop on a simple torque-driven inertia
plant tracking the paper's velocity references; the median, p95 and p99 of the
step's wall time are reported with the speed-up over a naive reference
implementation of eqs. (23)-(25) (np.linalg calls, per-step allocations,
pure-Python Hildreth) measured in the same run ("x naive" = naive median / row
median). The envelope rows come in two settings: the default envelope (reference
governor + rows with a tolerance band: the rows rarely act, the QP is skipped when
the clip satisfies them) and "rows only" (no governor, no band: the coupled QP is
solved on most steps), for which the backend's own solve time is also given and the
share of steps that needed it. The load average is printed: on a loaded machine the
p99 is set by preemptions (steps of several ms), not by the controller.

Then Hildreth (paper settings) shadows PIQP on the coupled problem ("rows only", so
that the rows are active): both get identical inputs, and the table gives Hildreth's
error against PIQP and its worst constraint violation before projection; and the
plant's excursions beyond the limits under both envelope settings.

First, the default session's controller (``configs/example3.toml``: 5 joints,
Hildreth, input-delay compensation and dead zone on), built as the runtime builds it,
runs the runtime's per-cycle calls ``update(obs)`` and ``info()`` on drives that apply
a command one sample late, report it in 1 mN·m and measure velocity with a 17-bit
encoder. Rows: the hot path, and as baseline in the same run the general path
(``fast_path = False``) with ``info()`` built from ``last`` as before the hot path
existed; runs alternate, and the commands of all runs must be bit-identical.

Usage: ``python tools/bench_control.py [--steps N] [--only-default]``
"""

from __future__ import annotations

import argparse
import gc
import os
import time
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

from exo_hil.config import load_config
from exo_hil.control import FFDLMFACC, ActuatorLimits, Envelope
from exo_hil.control.plants import DelayedDrives
from exo_hil.control.protocol import InfoValue, Observation
from exo_hil.runtime.controllers import build_controller

T = 0.001
#: ψ2 = T/J of the exoskeleton's five joints, for :class:`DelayedDrives`
EXO_B = (0.003, 0.004, 0.008, 0.012, 0.017)
C_REF = np.array([np.pi / 24, np.pi / 8, np.pi / 12, np.pi / 12, np.pi / 4])
P_REF = np.array([6.0, 5.0, 4.0, 3.0, 2.0])
GAMMA = {3: [255.0, 105.0, 51.0], 5: [255.0, 105.0, 51.0, 3.0, 6.0]}
PAPER: dict[str, Any] = {"rho": 1.0, "theta": 1.0, "zeta": 0.1, "lam": 0.6, "b": 1e-5}
LIMITS: dict[str, Any] = {"du_min": -0.02, "du_max": 0.02, "u_min": -10.0, "u_max": 10.0}


def reference(n: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Velocity reference y_d (steps+1, n) and position reference (spec §6)."""
    t = np.arange(steps + 1)[:, None] * T
    c, p = C_REF[:n], P_REF[:n]
    yd = c * (1 - np.cos(2 * np.pi * t / p))
    qd = c * t - c * p / (2 * np.pi) * np.sin(2 * np.pi * t / p)
    return yd, qd


def envelope(n: int, steps: int, with_position: bool = True, rows_only: bool = False) -> Envelope:
    """Limits the reference reaches: velocity at 80 % of its peak, and (optionally)
    the range of motion ending where the reference is at 70 % of the run.

    ``rows_only``: no reference governor and no tolerance band (the design before the
    governor), so that the coupled QP is active on most steps.
    """
    vmax = tuple(0.8 * 2 * C_REF[:n])
    _, qd = reference(n, steps)
    extra: dict[str, object] = {}
    if rows_only:
        extra = {
            "reference_governor": False,
            "velocity_tolerance_rad_s": 0.0,
            "position_tolerance_rad": 0.0,
        }
    return Envelope(
        velocity_min=tuple(-v for v in vmax),
        velocity_max=vmax,
        position_min=-0.2 if with_position else -np.inf,
        position_max=tuple(qd[int(0.7 * steps)]) if with_position else np.inf,
        period_s=T,
        penalty=1e4,
        **extra,  # type: ignore[arg-type]
    )


class Plant:
    """Inertias driven by torque with light coupling: Δy ≈ T M⁻¹ Δu."""

    def __init__(self, n: int) -> None:
        self.m_inv = np.linalg.inv(np.diag(np.linspace(0.3, 0.05, n)) + 0.01)
        self.y = np.zeros(n)
        self.q = np.zeros(n)

    def step(self, u: np.ndarray) -> None:
        self.y = self.y + T * (self.m_inv @ u) - 0.002 * self.y
        self.q = self.q + T * self.y


class NaiveMFACC:
    """A straightforward eqs. (23)-(25) with a pure-Python Hildreth (reference)."""

    def __init__(self, n: int, gamma: list[float]) -> None:
        self.n = n
        self.psi1 = np.eye(n)
        self.psi2 = np.eye(n)
        self.gamma = np.diag(gamma)
        self.y_prev = np.zeros(n)
        self.dy_prev = np.zeros(n)
        self.u_prev = np.zeros(n)
        self.du_prev = np.zeros(n)

    def step(self, y: np.ndarray, yd: np.ndarray) -> np.ndarray:
        n = self.n
        dy = y - self.y_prev
        h = np.concatenate([self.dy_prev, self.du_prev])
        psi = np.hstack([self.psi1, self.psi2])
        g = dy - psi @ h
        psi = psi + PAPER["theta"] * np.outer(g, h) / (PAPER["zeta"] + np.linalg.norm(h) ** 2)
        p1, p2 = psi[:, :n], psi[:, n:]
        if np.linalg.norm(p1) < PAPER["b"] or (np.sign(np.diag(p1)) != 1).any():
            p1 = np.eye(n)
        if np.linalg.norm(p2) < PAPER["b"] or (np.sign(np.diag(p2)) != 1).any():
            p2 = np.eye(n)
        self.psi1, self.psi2 = p1, p2
        e = yd - y - p1 @ dy
        E = (PAPER["lam"] + np.linalg.norm(p2) ** 2) * np.eye(n)
        F = -PAPER["rho"] * self.gamma @ p2.T @ e
        lb = np.maximum(LIMITS["du_min"], LIMITS["u_min"] - self.u_prev)
        ub = np.minimum(LIMITS["du_max"], LIMITS["u_max"] - self.u_prev)
        G = np.vstack([np.eye(n), -np.eye(n)])
        gam = np.concatenate([ub, -lb])
        e_inv = np.linalg.inv(E)
        H = (G @ e_inv @ G.T).tolist()
        K = (gam + G @ e_inv @ F).tolist()
        xi = [0.0] * (2 * n)
        for _ in range(20):
            old = list(xi)
            for i in range(2 * n):
                w = K[i] + sum(H[i][j] * xi[j] for j in range(2 * n) if j != i)
                xi[i] = max(0.0, -w / H[i][i])
            if sum((a - b) ** 2 for a, b in zip(xi, old, strict=True)) ** 0.5 < 0.01:
                break
        theta = -e_inv @ (F + G.T @ np.array(xi))
        u = np.clip(self.u_prev + theta, self.u_prev + lb, self.u_prev + ub)
        self.y_prev = y
        self.dy_prev = dy
        self.du_prev = u - self.u_prev
        self.u_prev = u
        return np.asarray(u)


def _step_naive(c: NaiveMFACC, y: np.ndarray, r: np.ndarray, q: np.ndarray) -> np.ndarray:
    return c.step(y, r)


def _step_with_q(c: FFDLMFACC, y: np.ndarray, r: np.ndarray, q: np.ndarray) -> np.ndarray:
    return np.asarray(c.step(y, r, q=q))


def time_loop(
    step: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray], n: int, steps: int
) -> np.ndarray:
    """Closed loop on the plant; returns per-step times in µs (first 10 % dropped)."""
    yd, _ = reference(n, steps)
    plant = Plant(n)
    times = np.empty(steps)
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for s in range(steps):
            y, q, r = plant.y, plant.q, yd[s + 1]
            t0 = clock()
            u = step(y, r, q)
            times[s] = clock() - t0
            plant.step(u)
    finally:
        gc.enable()
    return times[steps // 10 :] / 1000.0


def mfacc(
    n: int, qp: str, env: bool, steps: int, with_position: bool = True, rows_only: bool = False
) -> FFDLMFACC:
    return FFDLMFACC(
        n,
        **PAPER,
        limits=ActuatorLimits.build(n, **LIMITS),
        gamma=GAMMA[n],
        qp=qp,  # type: ignore[arg-type]
        envelope=envelope(n, steps, with_position, rows_only) if env else None,
        on_qp_failure="clip",
    )


class SolveTimer:
    """Wraps a controller's QP backend and records the wall time of each solve (µs)."""

    def __init__(self, ctrl: FFDLMFACC) -> None:
        solver = ctrl._solver  # a benchmark may look inside
        assert solver is not None
        self.inner = solver
        self.name = solver.name
        self.times: list[float] = []
        ctrl._solver = self  # type: ignore[assignment]
        ctrl.reset()  # the hot path binds the backend when it is built

    def solve(self, *args: object, **kwargs: object) -> object:
        t0 = time.perf_counter_ns()
        res = self.inner.solve(*args, **kwargs)  # type: ignore[arg-type]
        self.times.append((time.perf_counter_ns() - t0) / 1000.0)
        return res


def plant_excursions(
    n: int, steps: int, with_position: bool, rows_only: bool
) -> tuple[float, float]:
    """Largest velocity (rad/s) and position (rad) beyond the limits, PIQP backend."""
    yd, _ = reference(n, steps)
    plant = Plant(n)
    c = mfacc(n, "piqp", True, steps, with_position, rows_only)
    env = envelope(n, steps, with_position)
    v_hi, q_hi = np.asarray(env.velocity_max), np.asarray(env.position_max)
    pv, pq = 0.0, 0.0
    for s in range(steps):
        plant.step(c.step(plant.y, yd[s + 1], q=plant.q))
        if not np.isfinite(plant.y).all() or np.abs(plant.y).max() > 1e3:
            return np.inf, np.inf
        pv = max(pv, float(np.max(np.abs(plant.y) - v_hi)))
        pq = max(pq, float(np.max(plant.q - q_hi)), float(np.max(-0.2 - plant.q)))
    return pv, (pq if with_position else float("nan"))


def hildreth_vs_piqp(n: int, steps: int, with_position: bool) -> dict[str, float]:
    """Hildreth (paper settings) shadowing PIQP on the coupled problem (rows only)."""
    yd, _ = reference(n, steps)
    plant = Plant(n)
    ref = mfacc(n, "piqp", True, steps, with_position, rows_only=True)
    hil = mfacc(n, "hildreth", True, steps, with_position, rows_only=True)
    err_u, err_qp, viol, box_viol, sweeps, maxed = [], [], [], [], [], 0
    excess_ref, env = [], envelope(n, steps, with_position, rows_only=True)
    v_hi, q_hi = np.asarray(env.velocity_max), np.asarray(env.position_max)
    plant_v, plant_q = 0.0, 0.0
    for s in range(steps):
        y, q = plant.y, plant.q
        ua = ref.u_prev
        u_ref = ref.step(y, yd[s + 1], q=q, u_applied=ua)
        u_hil = hil.step(y, yd[s + 1], q=q, u_applied=ua)
        lr, lh = ref.last, hil.last
        err_u.append(float(np.max(np.abs(u_hil - u_ref))))
        err_qp.append(float(np.max(np.abs(lh.theta_qp - lr.theta_qp))))
        viol.append(lh.envelope_row_violation)
        box_viol.append(lh.box_violation)
        sweeps.append(lh.iterations)
        maxed += lh.status.value == "max_iter"
        excess_ref.append(lr.envelope_excess)
        plant.step(u_ref)
        plant_v = max(plant_v, float(np.max(plant.y - v_hi)))
        plant_q = max(plant_q, float(np.max(plant.q - q_hi)))
    return {
        "median |Δu| vs PIQP (N·m)": float(np.median(err_u)),
        "p99 |Δu| vs PIQP (N·m)": float(np.percentile(err_u, 99)),
        "max |Δu| vs PIQP (N·m)": float(np.max(err_u)),
        "median |Θ_qp| error, raw (N·m)": float(np.median(err_qp)),
        "median envelope-row violation before projection (rad/s)": float(np.median(viol)),
        "p99 envelope-row violation before projection (rad/s)": float(np.percentile(viol, 99)),
        "worst envelope-row violation before projection (rad/s)": float(np.max(viol)),
        "worst box violation before projection (N·m)": float(np.max(box_viol)),
        "median sweeps": float(np.median(sweeps)),
        "share of steps at iter_max": maxed / steps,
        "PIQP: max slack used (envelope excess, rad/s)": float(np.max(excess_ref)),
        "plant under PIQP: max velocity above limit (rad/s)": plant_v,
        "plant under PIQP: max position above limit (rad)": plant_q,
    }


def info_via_last(ctrl: FFDLMFACC) -> dict[str, InfoValue]:
    """``info()`` built from ``last`` (the reference the buffer-reading one must equal)."""
    return ctrl.last.as_info(ctrl.name)


def session_cycles(
    steps: int, hot: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, InfoValue]]:
    """The default controller's per-cycle calls on :class:`DelayedDrives`.

    Returns update and info times in µs (first 10 % dropped), the commands (bytes
    compared by the caller) and the last info dict.
    """
    ctrl = build_controller(load_config(None))
    assert isinstance(ctrl, FFDLMFACC) and ctrl.input_delay == 1
    ctrl.fast_path = hot
    info: Callable[[], dict[str, InfoValue]] = ctrl.info if hot else partial(info_via_last, ctrl)
    n = ctrl.n
    amp, period = C_REF[:n], P_REF[:n]
    drives = DelayedDrives(EXO_B)
    zeros = np.zeros(n)
    t_update = np.empty(steps)
    t_info = np.empty(steps)
    commands = np.empty((steps, n))
    clock = time.perf_counter_ns
    last: dict[str, InfoValue] = {}
    gc.disable()
    try:
        for s in range(steps):
            y_ref_next = amp * (1.0 - np.cos(2.0 * np.pi * (s + 1) * T / period))
            obs = Observation(
                t_s=s * T,
                q_rad=drives.q.copy(),
                dq_rad_s=drives.measure(),
                u_applied_nm=drives.latched.copy() if s else None,
                q_ref_rad=zeros,
                dq_ref_rad_s=zeros,
                ddq_ref_rad_s2=zeros,
                dq_ref_next_rad_s=y_ref_next,
            )
            t0 = clock()
            u = ctrl.update(obs)
            t1 = clock()
            last = info()
            t2 = clock()
            t_update[s] = t1 - t0
            t_info[s] = t2 - t1
            commands[s] = u
            drives.command(u)
    finally:
        gc.enable()
    k = steps // 10
    return t_update[k:] / 1000.0, t_info[k:] / 1000.0, commands, last


def default_session_rows(steps: int) -> None:
    """Hot vs general path of the default controller, alternating runs (see module doc)."""
    print(
        f"Default session controller (configs/example3.toml: 5 joints, hildreth, delay "
        f"compensation, dead zone), {steps} cycles per run, µs"
    )
    header = f"{'path':<34} {'update med':>10} {'p99':>8} {'info med':>9} {'p99':>8}"
    print(header)
    print("-" * len(header))
    times: dict[bool, tuple[list[np.ndarray], list[np.ndarray]]] = {True: ([], []), False: ([], [])}
    reference: np.ndarray | None = None
    infos: list[dict[str, InfoValue]] = []
    for _ in range(2):
        for hot in (True, False):
            tu, ti, commands, last = session_cycles(steps, hot)
            times[hot][0].append(tu)
            times[hot][1].append(ti)
            infos.append(last)
            if reference is None:
                reference = commands
            elif commands.tobytes() != reference.tobytes():
                raise SystemExit("hot and general path commands differ: not bit-identical")
    if any(i != infos[0] for i in infos):
        raise SystemExit("hot path info() differs from the one built from `last`")
    med: dict[bool, tuple[float, float]] = {}
    for hot, label in (
        (False, "general path, info() from last"),
        (True, "hot path, info() from buffers"),
    ):
        tu = np.concatenate(times[hot][0])
        ti = np.concatenate(times[hot][1])
        med[hot] = (float(np.median(tu)), float(np.median(ti)))
        print(
            f"{label:<34} {med[hot][0]:>10.1f} {np.percentile(tu, 99):>8.1f} "
            f"{med[hot][1]:>9.1f} {np.percentile(ti, 99):>8.1f}"
        )
    up, inf = med[False][0] / med[True][0], med[False][1] / med[True][1]
    print(f"speed-up: update {up:.2f}x, info {inf:.2f}x; commands and info bit-identical")
    print()


def asmc_rows(steps: int) -> None:
    """ASMC's update on the default session's 5 joints (its nominal model), and the
    regressor it spends it on against the textbook recursion, in the same run."""
    from exo_hil.config import load_config
    from exo_hil.control.asmc import ASMC
    from exo_hil.control.regressor_jit import CompiledRegressor
    from exo_hil.control.rigid_body import regressor, regressor_reference
    from exo_hil.runtime.controllers import build_controller, nominal_model

    cfg = load_config(None, overrides={"controller.name": "asmc"}, environ={})
    ctrl = build_controller(cfg)
    assert isinstance(ctrl, ASMC)
    model = nominal_model(cfg)
    n = cfg.robot.n
    rng = np.random.default_rng(0)
    q, dq, qr, dqr, ddqr = (rng.uniform(-0.5, 0.5, n) for _ in range(5))

    def timed(call: Callable[[], object]) -> float:
        times = []
        for _ in range(steps):
            t0 = time.perf_counter()
            call()
            times.append(time.perf_counter() - t0)
        return float(np.median(times[steps // 10 :])) * 1e6

    compiled = CompiledRegressor(model)
    step = timed(lambda: ctrl.step(q, dq, qr, dqr, ddqr))
    jit = timed(lambda: compiled(q, dq, dqr, ddqr))
    fast = timed(lambda: regressor(model, q, dq, dqr, ddqr))
    ref = timed(lambda: regressor_reference(model, q, dq, dqr, ddqr))
    print(f"ASMC ({n} joints, nominal model), {steps} calls per row, median µs")
    print(f"  step() (compiled)      {step:8.1f}   (FFDL-MFACC's default update: see above)")
    gain = f"{ref / jit:.1f}x the reference, {fast / jit:.1f}x numpy's"
    print(f"  regressor, compiled    {jit:8.1f}   {gain}")
    print(f"  regressor (numpy)      {fast:8.1f}   {ref / fast:.2f}x the reference")
    print(f"  regressor_reference    {ref:8.1f}   baseline")
    print()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000, help="steps per timing run")
    parser.add_argument(
        "--only-default", action="store_true", help="only the default session controller rows"
    )
    args = parser.parse_args()
    steps = args.steps
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"load average (1, 5, 15 min): {load} on {os.cpu_count()} CPUs")
    default_session_rows(steps)
    if args.only_default:
        return
    asmc_rows(min(steps, 2000))
    print(f"FFDL-MFACC step time, closed loop, {steps} steps per row (µs; first 10 % dropped)")
    header = (
        f"{'n':>2} {'backend':<22} {'envelope':<10} {'median':>8} {'p95':>8} {'p99':>9} "
        f"{'x naive':>8} {'solves':>7} {'solve med':>9} {'solve p99':>9}"
    )
    print(header)
    print("-" * len(header))
    for n in (3, 5):
        naive = NaiveMFACC(n, GAMMA[n])
        t_naive = time_loop(partial(_step_naive, naive), n, steps)
        med_naive = float(np.median(t_naive))
        rows: list[tuple[str, str, np.ndarray, list[float]]] = []
        for qp, env, rows_only in [
            ("auto", False, False),
            ("hildreth", False, False),
            ("piqp", False, False),
            ("auto", True, False),
            ("hildreth", True, False),
            ("piqp", True, False),
            ("hildreth", True, True),
            ("piqp", True, True),
        ]:
            c = mfacc(n, qp, env, steps, rows_only=rows_only)
            label = f"{qp} ({c.backend})" if qp == "auto" else qp
            timer = SolveTimer(c) if env else None
            t = time_loop(partial(_step_with_q, c), n, steps)
            kind = ("rows only" if rows_only else "default") if env else "no"
            rows.append((label, kind, t, timer.times[steps // 10 :] if timer else []))
        rows.append(("naive eqs. 23-25", "no", t_naive, []))
        for label, kind, t, st in rows:
            med = float(np.median(t))
            solves = f"{len(st) / len(t):>6.0%}" if kind != "no" else f"{'-':>7}"
            s_med = f"{np.median(st):>9.1f}" if st else f"{'-':>9}"
            s_p99 = f"{np.percentile(st, 99):>9.1f}" if st else f"{'-':>9}"
            print(
                f"{n:>2} {label:<22} {kind:<10} {med:>8.1f} {np.percentile(t, 95):>8.1f} "
                f"{np.percentile(t, 99):>9.1f} {med_naive / med:>7.2f}x {solves} {s_med} {s_p99}"
            )
    print()
    print("Plant excursions beyond the envelope (PIQP backend; inf = diverged)")
    print(
        f"{'n':>2} {'limits':<26} {'envelope':<10} {'velocity (rad/s)':>17} {'position (rad)':>15}"
    )
    for with_position in (False, True):
        for n in (3, 5):
            for rows_only in (False, True):
                pv, pq = plant_excursions(n, steps, with_position, rows_only)
                lim = "velocity + range of motion" if with_position else "velocity"
                kind = "rows only" if rows_only else "default"
                print(f"{n:>2} {lim:<26} {kind:<10} {pv:>17.3e} {pq:>15.3e}")
    print()
    print("Hildreth (iter_max = 20, eps0 = 0.01) vs PIQP on the coupled envelope problem")
    print("  (rows only, so that they are active; envelope-row violations are in rad/s;")
    print("  position limits enter the rows as velocity bounds (q_max - q)/T, so v rad/s")
    print("  there is v·T rad of position)")
    for with_position in (False, True):
        print(f"  envelope: velocity{' + range of motion' if with_position else ' only'}")
        for n in (3, 5):
            stats = hildreth_vs_piqp(n, steps, with_position)
            for k, v in stats.items():
                print(f"  n={n}  {k:<58} {v:.3e}")


if __name__ == "__main__":
    main()
