"""FFDL-MFACC's preallocated state: every buffer the law reads or writes, by name.

One :class:`MFACCWorkspace` per controller. The checked step
(:meth:`~exo_hil.control.mfacc.FFDLMFACC.step` with its input checks and every
backend) and the hot steps (:mod:`~exo_hil.control.mfacc_hot`, the checks
skipped) run the same in-place kernels on these buffers, and the reports
(:mod:`~exo_hil.control.mfacc_report`) read them; nothing is allocated per sample.
The estimator's own buffers (Δy(s), Δy(s-1), Δu(s-1), r, -Ψᵀ) are viewed here under
the same names the law uses.
"""

from __future__ import annotations

import numpy as np

from exo_hil.control._checks import FloatArray
from exo_hil.control.envelope import EnvelopeRows
from exo_hil.control.estimator import PPJMEstimator
from exo_hil.control.limits import ActuatorLimits
from exo_hil.control.qp import QPStatus

#: (QP solution x, u_LB, u_UB, rows G, bounds h, with rows): what the violations of
#: the last QP are computed from, lazily
ViolationSource = tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, bool]


class MFACCWorkspace:
    """Buffers of one FFDL-MFACC controller (shapes for n joints, delay d, m rows).

    Signals of sample s (all float64, shape (n,) unless said):

    - ``past`` (2n) = ``[y(s-1); y_d(s)]``, viewed as ``y_prev`` and ``ref_prev``;
    - ``u_prev``: the best-known u(s-1) (our command, or the reported ``u_applied``);
      after a step it holds u(s);
    - ``dy``, ``dy_prev``, ``du_prev``, ``ref_error`` (= y_d(s+1) - y(s), or its
      delay-compensated form): views of the estimator's vector
      ``[Δy(s-1); Δu(s-1); Δy(s); ·; r; ·]``;
    - ``e_star``: e*(s) of eq. (25); ``theta_unc``: Θ_unc; ``theta_qp``: the QP's
      Θ before the projection into the hard box; ``theta``: Θ*(s) (the checked
      step's scratch); ``inv_scale`` (0-d): 1 / (λ + ||ψ̂2||²);
    - ``box_lower``, ``box_upper``: u_LB, u_UB of eq. (15) (views of the QP's
      variable bounds ``x_lower``, ``x_upper``); ``u_range`` (2, n) =
      ``[U_min; U_max]`` and ``range_room`` (2, n) = ``[U_min - u(s-1); U_max - u(s-1)]``;
    - ``empty_joints`` (bool): where the last step's box was empty, the joints it
      moved toward the range at the maximum rate (spec §4).

    Input-delay compensation (d >= 1):

    - ``du_in_flight`` (d, n): ``[Δu(s-1-d) .. Δu(s-2)]`` at the start of step s,
      ``[Δu(s-d) .. Δu(s-1)]`` after it; ``du_latest``: Δu(s-1) while the estimator
      is fed the older one;
    - ``inputs`` (3n) = ``[y(s) | y_d(s+1) | q(s)]``, so that ``[Δy(s); y_d(s+1) -
      y_d(s)] = inputs[:2n] - past`` is one subtraction into ``dy_and_ref_step``;
    - ``prediction`` (2n) = ``[ŷ(s+d) | y_d(s+1+d)]`` (``y_ahead``, ``ref_ahead``);
    - ``psi1_product``, ``psi2_product``: -ψ̂1 Δŷ and -ψ̂2 Δu of the predictor;
    - ``u_base``: u(s-1) kept while u(s) is written over ``u_prev``.

    The velocity low-pass (``velocity_filter`` < 1): ``y_filtered`` = y_f(s-1) and
    ``y_filter_next`` = y_f(s) until the step succeeds (``filter_primed``: y_f exists).
    Its second stage (order 2): ``y_stage``, ``y_stage_next``; ``level_correction`` =
    y_f(s) - y(s), added to e* when the filter is kept out of e*'s level term.
    The increment dead band: ``deadband_magnitude`` = |Θ*|, ``deadband_keep`` (bool);
    carried: ``deadband_sum`` (scratch) and ``deadband_carry``, the increments
    requested and not applied yet.

    The QP of eqs. (17)-(18), divided by E (same minimiser): ``qp_hessian`` =
    diag(I, penalty·I) (the slack part rewritten per solve), ``qp_linear`` =
    ``[-Θ_unc; 0]``, ``rows`` (m, n + slacks) and ``row_bounds`` (m) of the envelope,
    ``slack_weights``; ``no_rows``/``no_row_bounds``: the empty row set of the
    box problem.

    The step record (what the reports need about the last step): ``steps``,
    ``status``, ``iterations``, ``backend_used``, ``sweeps_pending`` (Algorithm 1's
    count to be computed from Θ_unc and Θ_qp), ``far_at`` (the delay hot step's
    ``steps`` after a step whose box was the rate box), ``violations`` (a
    :data:`ViolationSource` or None), ``had_empty``, ``maybe_empty`` (the next box may
    be empty: u(s-1) came from outside or was an empty-box step), ``maybe_empty_now``
    and ``hot_last`` (the last step was the box/envelope hot step without a delay).
    """

    def __init__(
        self,
        estimator: PPJMEstimator,
        limits: ActuatorLimits,
        input_delay: int,
        rows: EnvelopeRows | None,
    ) -> None:
        n = estimator.n
        self.n = n
        self.limits = limits
        est = estimator
        self.past = np.zeros(2 * n)
        self.y_prev = self.past[:n]
        self.ref_prev = self.past[n:]
        self.u_prev = np.zeros(n)
        self.dy = est.dy
        self.dy_prev = est.dy_prev
        self.du_prev = est.du_prev
        self.ref_error = est.r
        self.e_star = np.empty(n)
        self.theta_unc = np.empty(n)
        self.theta_qp = np.empty(n)
        self.theta = np.empty(n)
        self.inv_scale = np.zeros(())
        self.du_in_flight = np.zeros((input_delay, n))
        self.du_latest = np.zeros(n)
        self.inputs = np.zeros(3 * n)
        self.dy_and_ref_step = est.w[2 * n : 4 * n]  # the estimator's unused zero block
        self.prediction = np.empty(2 * n)
        self.y_ahead = self.prediction[:n]
        self.ref_ahead = self.prediction[n:]
        self.psi1_product = np.empty(n)
        self.psi2_product = np.empty(n)
        self.u_base = np.empty(n)
        self.y_filtered = np.zeros(n)
        self.deadband_magnitude = np.empty(n)
        self.deadband_keep = np.empty(n, dtype=bool)
        self.deadband_sum = np.empty(n)
        self.deadband_carry = np.zeros(n)
        self.y_stage = np.zeros(n)
        self.y_stage_next = np.empty(n)
        self.level_correction = np.zeros(n)
        self.y_filter_next = np.empty(n)
        self.u_range = np.vstack([limits.u_min, limits.u_max])
        self.range_room = np.empty((2, n))
        self.empty_joints = np.zeros(n, dtype=bool)
        slacks = rows.n_slack if rows is not None else 0
        m = rows.m if rows is not None else 0
        nx = n + slacks
        self.qp_hessian = np.zeros((nx, nx), order="F")
        self.qp_hessian[:n, :n] = np.eye(n)
        if rows is not None:
            self.qp_hessian[n:, n:] = rows.env.penalty * np.eye(slacks)
        self.qp_linear = np.zeros(nx)
        self.x_lower = np.full(nx, -np.inf)
        self.x_upper = np.full(nx, np.inf)
        self.box_lower = self.x_lower[:n]
        self.box_upper = self.x_upper[:n]
        self.rows = np.zeros((m, nx), order="F")
        self.row_bounds = np.zeros(m)
        if rows is not None:
            rows.set_slack_columns(self.rows)
        self.slack_weights = np.zeros(slacks)
        self.slack_diagonal = (np.arange(n, nx), np.arange(n, nx))
        self.no_rows = np.zeros((0, nx), order="F")
        self.no_row_bounds = np.zeros(0)
        self.clear_record("clip")

    def clear_record(self, backend: str) -> None:
        """The step record before any step (``backend``: the configured one)."""
        self.steps = 0
        self.status = QPStatus.SOLVED
        self.iterations = 0
        self.backend_used = backend
        self.sweeps_pending = False
        self.far_at = -1
        self.violations: ViolationSource | None = None
        self.had_empty = False
        self.maybe_empty = False
        self.maybe_empty_now = True
        self.hot_last = False
        self.filter_primed = False
        self.empty_joints[:] = False
        self.du_in_flight[:] = 0.0
        self.deadband_carry[:] = 0.0
