"""Dense convex QP backends behind one small protocol (eqs. 17-20, Algorithm 1).

Every backend minimises ``½ xᵀPx + qᵀx`` subject to ``G x <= h`` and, optionally,
``x_lb <= x <= x_ub`` (bounds are a separate argument so that solvers with native
bound handling can use it; Hildreth folds them into rows of G). P must be symmetric
positive definite.

Backends: :class:`HildrethSolver` (the paper's Algorithm 1), :class:`PiqpSolver`
(interior point, piqp's dense solver) and :class:`ClipSolver` (the closed form of
the paper's problem: P a multiple of I and axis-aligned constraints only).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from exo_hil.control._checks import FloatArray
from exo_hil.errors import ControlError, SolverError


class QPStatus(enum.Enum):
    """Outcome of a QP solve."""

    SOLVED = "solved"
    MAX_ITER = "max_iter"
    INFEASIBLE = "infeasible"
    NUMERICAL = "numerical"
    ERROR = "error"

    @property
    def usable(self) -> bool:
        """True when ``x`` may be used (after projection): solved or max_iter."""
        return self in (QPStatus.SOLVED, QPStatus.MAX_ITER)


@dataclass(frozen=True, eq=False)
class QPResult:
    """Result of one solve.

    Attributes
    ----------
    x : ndarray, shape (nx,)
        The (approximate) minimiser; not guaranteed feasible unless ``status`` is
        ``SOLVED`` with an exact backend.
    status : QPStatus
    iterations : int
        Sweeps (Hildreth), interior-point iterations (PIQP) or 0 (closed form, or
        unconstrained optimum feasible).
    """

    x: FloatArray
    status: QPStatus
    iterations: int


@runtime_checkable
class QPSolver(Protocol):
    """The QP seam: ``solve(P, q, G, h) -> QPResult`` (dense arrays)."""

    name: str

    def solve(
        self,
        P: FloatArray,
        q: FloatArray,
        G: FloatArray,
        h: FloatArray,
        *,
        x_lb: FloatArray | None = None,
        x_ub: FloatArray | None = None,
    ) -> QPResult:
        """Minimise ½xᵀPx + qᵀx s.t. Gx <= h (and x_lb <= x <= x_ub when given).

        Shapes: P (nx, nx), q (nx,), G (m, nx), h (m,), bounds (nx,), ±inf allowed.
        """
        ...


def _diagonal_or_none(P: FloatArray) -> FloatArray | None:
    """Return P's diagonal if P is diagonal (zero off-diagonals), else None."""
    d = P.diagonal()
    if np.count_nonzero(P) == np.count_nonzero(d):
        return d
    return None


def _rows_with_bounds(
    G: FloatArray, h: FloatArray, x_lb: FloatArray | None, x_ub: FloatArray | None
) -> tuple[FloatArray, FloatArray]:
    """Append the finite bounds as rows ``x_i <= ub_i`` / ``-x_i <= -lb_i``."""
    nx = G.shape[1]
    eye = np.eye(nx)
    blocks_g = [G]
    blocks_h = [h]
    if x_ub is not None:
        keep = np.isfinite(x_ub)
        blocks_g.append(eye[keep])
        blocks_h.append(x_ub[keep])
    if x_lb is not None:
        keep = np.isfinite(x_lb)
        blocks_g.append(-eye[keep])
        blocks_h.append(-x_lb[keep])
    if len(blocks_g) == 1:
        return G, h
    return np.vstack(blocks_g), np.concatenate(blocks_h)


class HildrethSolver:
    """Hildreth's dual coordinate ascent, Algorithm 1 of the paper (eqs. 19-20).

    Dual: ``min_{ξ>=0} ½ ξᵀHξ + ξᵀK`` with ``H = G P⁻¹ Gᵀ`` and
    ``K = h + G P⁻¹ q``; Gauss-Seidel sweeps
    ``ξ_i = max(0, -(K_i + Σ_{j≠i} H_ij ξ_j) / H_ii)`` using the newest ξ_j, from
    ``ξ⁰ = 0``, until ``||ξ^iter - ξ^{iter-1}||_2 < eps0`` or ``iter = iter_max``.
    Then ``x = -P⁻¹ (q + Gᵀ ξ)`` (eq. 20). P⁻¹Gᵀ is formed once per solve (a
    division when P is diagonal, a Cholesky solve otherwise); the sweep itself uses
    no inverse. If the unconstrained optimum ``-P⁻¹q`` is feasible it is returned
    with 0 iterations.

    The result is approximate: on coupled problems 20 sweeps leave errors and
    constraint violations of order eps0 (measure them; see ``tools/bench_control.py``).
    """

    name = "hildreth"

    def __init__(self, iter_max: int = 20, eps0: float = 0.01) -> None:
        if isinstance(iter_max, bool) or not isinstance(iter_max, int) or iter_max < 1:
            raise ControlError(f"expected iter_max as an integer >= 1, got {iter_max!r}")
        if not (math.isfinite(eps0) and eps0 > 0):
            raise ControlError(f"expected eps0 > 0, got {eps0!r}")
        self.iter_max = iter_max
        self.eps0 = float(eps0)

    def solve(
        self,
        P: FloatArray,
        q: FloatArray,
        G: FloatArray,
        h: FloatArray,
        *,
        x_lb: FloatArray | None = None,
        x_ub: FloatArray | None = None,
    ) -> QPResult:
        """Solve the QP by Algorithm 1; see the class docstring."""
        G, h = _rows_with_bounds(G, h, x_lb, x_ub)
        d = _diagonal_or_none(P)
        if d is not None:
            if not (d > 0).all():
                return QPResult(np.full(q.shape, np.nan), QPStatus.NUMERICAL, 0)
            x0 = -q / d
            pinv_gt = G.T / d[:, None]
        else:
            try:
                chol = np.linalg.cholesky(P)
            except np.linalg.LinAlgError:
                return QPResult(np.full(q.shape, np.nan), QPStatus.NUMERICAL, 0)
            rhs = np.column_stack([-q, G.T])
            sol = np.linalg.solve(chol.T, np.linalg.solve(chol, rhs))
            x0 = sol[:, 0]
            pinv_gt = sol[:, 1:]
        m = G.shape[0]
        if m == 0 or (G @ x0 <= h).all():
            return QPResult(x0, QPStatus.SOLVED, 0)
        H = G @ pinv_gt
        K = h - G @ x0
        xi, sweeps, converged, infeasible = self._sweeps(H, K)
        x = x0 - pinv_gt @ np.asarray(xi)
        if infeasible:
            return QPResult(x, QPStatus.INFEASIBLE, sweeps)
        if not np.isfinite(x).all():
            return QPResult(x, QPStatus.NUMERICAL, sweeps)
        return QPResult(x, QPStatus.SOLVED if converged else QPStatus.MAX_ITER, sweeps)

    def _sweeps(self, H: FloatArray, K: FloatArray) -> tuple[list[float], int, bool, bool]:
        """Run the Gauss-Seidel sweeps of Algorithm 1 on scalars (m is small)."""
        m = K.shape[0]
        hl: list[list[float]] = H.tolist()
        kl: list[float] = K.tolist()
        diag = [hl[i][i] for i in range(m)]
        # A zero row of G: the constraint reads 0 <= h_i, infeasible when h_i < 0.
        infeasible = any(diag[i] <= 0.0 and kl[i] < 0.0 for i in range(m))
        rows = [i for i in range(m) if diag[i] > 0.0]
        xi = [0.0] * m
        r = [0.0] * m  # r = H ξ, kept up to date as ξ changes
        eps2 = self.eps0 * self.eps0
        sweeps = 0
        converged = False
        while sweeps < self.iter_max:
            sweeps += 1
            change2 = 0.0
            for i in rows:
                hii = diag[i]
                xi_i = xi[i]
                w = -(kl[i] + r[i] - hii * xi_i) / hii
                new = w if w > 0.0 else 0.0
                delta = new - xi_i
                if delta != 0.0:
                    xi[i] = new
                    change2 += delta * delta
                    hrow = hl[i]  # H is symmetric: column i == row i
                    for j in range(m):
                        r[j] += delta * hrow[j]
            if change2 < eps2:
                converged = True
                break
        return xi, sweeps, converged, infeasible


def hildreth_box_sweeps(
    x_unc: FloatArray, x_clip: FloatArray, iter_max: int, eps0: float
) -> tuple[int, QPStatus]:
    """Sweeps and status of Algorithm 1 on the paper's box problem, without running it.

    The problem (posed divided by E, as the controller does): ``P = I``, ``q = -x_unc``,
    bounds ``lb <= x <= ub`` (folded into rows ``G = [I; -I]``, ``h = [ub; -lb]``),
    ``x_clip = clip(x_unc, lb, ub)`` with ``lb <= ub``.

    Proof that Algorithm 1 ends at ``x_clip``: ``H = G Gᵀ`` couples row i (upper)
    only with row n+i (lower), with ``H_ii = 1`` and ``H_{i,n+i} = -1``;
    ``K = h - G x_unc`` gives ``K_i = ub_i - x_unc_i``, ``K_{n+i} = x_unc_i - lb_i``.
    Sweep 1, row i: ``ξ_i = max(0, x_unc_i - ub_i)``; row n+i:
    ``ξ_{n+i} = max(0, ξ_i + lb_i - x_unc_i)``, which is ``lb_i - x_unc_i`` if
    ``x_unc_i < lb_i`` and 0 otherwise (``ξ_i > 0`` implies ``ξ_i + lb_i - x_unc_i
    = lb_i - ub_i <= 0``). Then ``x = x_unc - Gᵀξ = x_unc - ξ_i + ξ_{n+i} = x_clip``,
    and sweep 2 reproduces every ξ (each row's right-hand side is unchanged), so its
    change is zero up to round-off (a few ulp, far below any ``eps0 >= 1e-9``).
    With the stopping rule of Algorithm 1 (``||ξ^k - ξ^{k-1}||_2 < eps0``, after the
    feasibility short cut) the count is therefore: 0 if ``x_unc`` is feasible; 1 if
    sweep 1 moved ξ by less than eps0, i.e. ``||x_unc - x_clip||_2 < eps0``; else 2
    (1 with ``MAX_ITER`` if ``iter_max == 1``). ``tests/control/test_qp.py`` checks
    this against :class:`HildrethSolver` itself.
    """
    d = x_unc - x_clip
    change2 = float(d.dot(d))
    if change2 == 0.0:
        return 0, QPStatus.SOLVED
    if change2 < eps0 * eps0:
        return 1, QPStatus.SOLVED
    if iter_max == 1:
        return 1, QPStatus.MAX_ITER
    return 2, QPStatus.SOLVED


def hildreth_box_sweeps_list(
    x_unc: list[float], x_clip: list[float], iter_max: int, eps0: float
) -> tuple[int, QPStatus]:
    """:func:`hildreth_box_sweeps` on lists, in scalar arithmetic: the same result.

    Its decisions are ``||x_unc - x_clip||² == 0``, which holds in any summation
    order exactly when every rounded square is 0, and ``< eps0²``, where a scalar sum
    and a BLAS dot differ only by rounding (relative ~n·1e-16); within 1e-9
    (relative) of eps0² the numpy version decides.
    """
    if x_unc == x_clip:  # every difference 0
        return 0, QPStatus.SOLVED
    change2 = 0.0
    for a, b in zip(x_unc, x_clip, strict=True):
        d = a - b
        change2 += d * d
    if change2 == 0.0:
        return 0, QPStatus.SOLVED
    e2 = eps0 * eps0
    if abs(change2 - e2) <= 1e-9 * e2:
        return hildreth_box_sweeps(np.array(x_unc), np.array(x_clip), iter_max, eps0)
    if change2 < e2:
        return 1, QPStatus.SOLVED
    if iter_max == 1:
        return 1, QPStatus.MAX_ITER
    return 2, QPStatus.SOLVED


_PIQP_STATUS: dict[int, QPStatus] = {
    1: QPStatus.SOLVED,
    -1: QPStatus.MAX_ITER,
    -2: QPStatus.INFEASIBLE,
    -3: QPStatus.INFEASIBLE,
    -8: QPStatus.NUMERICAL,
}


class PiqpSolver:
    """piqp's dense interior-point solver, set up once and updated every solve.

    The solver is (re-)set up only when the problem's dimensions or the presence of
    bounds change; otherwise ``update`` replaces every matrix and vector. Every
    status is mapped to :class:`QPStatus` (piqp does not raise on infeasibility).

    Parameters
    ----------
    eps_abs, eps_rel : float
        piqp's residual tolerances; the duality-gap tolerances are set to the same
        values (piqp's defaults, 1e-8 and 1e-9, leave errors of ~1e-7 in x; these
        make it agree with the closed form to ~1e-10 on the paper's problem).
    max_iter : int
        piqp's iteration cap.
    polish : bool
        After a solved status, re-solve the KKT system on the constraints the
        interior point left (numerically) tight and keep that point if it is
        feasible and its multipliers are >= 0: the exact vertex instead of an
        interior approximation (errors ~1e-7 -> ~1e-15). One small dense solve.
    """

    name = "piqp"

    def __init__(
        self,
        eps_abs: float = 1e-10,
        eps_rel: float = 1e-11,
        max_iter: int = 100,
        *,
        polish: bool = True,
    ) -> None:
        import piqp  # local: importing exo_hil.control must not require piqp

        self._piqp: Any = piqp
        self._solver: Any = None
        self._key: tuple[int, int, bool, bool] | None = None
        self.eps_abs = float(eps_abs)
        self.eps_rel = float(eps_rel)
        self.max_iter = int(max_iter)
        self.polish = bool(polish)

    def solve(
        self,
        P: FloatArray,
        q: FloatArray,
        G: FloatArray,
        h: FloatArray,
        *,
        x_lb: FloatArray | None = None,
        x_ub: FloatArray | None = None,
    ) -> QPResult:
        """Solve with piqp; see the class docstring."""
        m, nx = G.shape
        key = (nx, m, x_lb is not None, x_ub is not None)
        Pf = P if P.flags.f_contiguous else np.asfortranarray(P)
        g_arg = (G if G.flags.f_contiguous else np.asfortranarray(G)) if m else None
        h_arg = h if m else None
        if key != self._key:
            solver = self._piqp.DenseSolver()
            st = solver.settings
            st.eps_abs = self.eps_abs
            st.eps_rel = self.eps_rel
            st.eps_duality_gap_abs = self.eps_abs
            st.eps_duality_gap_rel = self.eps_rel
            st.max_iter = self.max_iter
            st.verbose = False
            solver.setup(Pf, q, None, None, g_arg, None, h_arg, x_lb, x_ub)
            self._solver = solver
            self._key = key
        else:
            self._solver.update(P=Pf, c=q, G=g_arg, h_u=h_arg, x_l=x_lb, x_u=x_ub)
        raw = self._solver.solve()
        result = self._solver.result
        status = _PIQP_STATUS.get(int(raw.value), QPStatus.ERROR)
        x = np.array(result.x, dtype=np.float64)
        if status.usable and not math.isfinite(x.dot(x)):
            status = QPStatus.NUMERICAL
        if status is QPStatus.SOLVED and self.polish:
            x = _polish(P, q, G, h, x_lb, x_ub, x)
        return QPResult(x, status, int(result.info.iter))


def _polish(
    P: FloatArray,
    q: FloatArray,
    G: FloatArray,
    h: FloatArray,
    x_lb: FloatArray | None,
    x_ub: FloatArray | None,
    x: FloatArray,
    tight: float = 1e-6,
) -> FloatArray:
    """Exact solution on the active set guessed from x, if it checks out; else x.

    A pair of tight rows ``a x <= b`` and ``-a x <= -b`` (a fixed variable,
    ``x_lb == x_ub``) is one equality: it enters the KKT system once and its
    multiplier may have either sign (keeping both would make the system singular).
    """
    Ga, ha = _rows_with_bounds(G, h, x_lb, x_ub)
    act_idx = np.flatnonzero((ha - Ga @ x) <= tight * (1.0 + np.abs(ha))).tolist()
    keep: list[int] = []
    equality: list[bool] = []
    for i in act_idx:
        partner = next(
            (k for k, j in enumerate(keep) if np.array_equal(Ga[j], -Ga[i]) and ha[j] == -ha[i]),
            None,
        )
        if partner is None:
            keep.append(i)
            equality.append(False)
        else:
            equality[partner] = True
    k = len(keep)
    nx = x.shape[0]
    if k > nx:
        return x
    A = Ga[keep]
    kkt = np.zeros((nx + k, nx + k))
    kkt[:nx, :nx] = P
    kkt[:nx, nx:] = A.T
    kkt[nx:, :nx] = A
    rhs = np.concatenate([-q, ha[keep]])
    try:
        sol = np.linalg.solve(kkt, rhs)
    except np.linalg.LinAlgError:
        return x
    xp, lam = sol[:nx], sol[nx:]
    lam = np.where(equality, np.abs(lam), lam) if k else lam
    scale = 1.0 + float(np.max(np.abs(ha), initial=0.0))
    if (lam >= -1e-9 * (1.0 + float(np.max(np.abs(lam), initial=0.0)))).all() and (
        Ga @ xp <= ha + 1e-12 * scale
    ).all():
        return xp
    return x


class ClipSolver:
    """Closed form of the paper's QP: P = c·I (c > 0) and axis-aligned constraints.

    Then the problem separates per coordinate and the optimum is the unconstrained
    minimiser ``-q/c`` clipped to the box (spec §5). Rows of G must each have one
    nonzero entry; otherwise :class:`SolverError` is raised. An empty box gives
    status ``INFEASIBLE`` (x is then the clip with the upper bound winning).
    """

    name = "clip"

    def solve(
        self,
        P: FloatArray,
        q: FloatArray,
        G: FloatArray,
        h: FloatArray,
        *,
        x_lb: FloatArray | None = None,
        x_ub: FloatArray | None = None,
    ) -> QPResult:
        """Solve in closed form; see the class docstring."""
        nx = q.shape[0]
        d = _diagonal_or_none(P)
        if d is None or not (d > 0).all() or not np.all(d == d[0]):
            raise SolverError("clip backend expects P = c·I with c > 0, got a different P")
        lb = np.full(nx, -np.inf) if x_lb is None else np.array(x_lb, dtype=np.float64)
        ub = np.full(nx, np.inf) if x_ub is None else np.array(x_ub, dtype=np.float64)
        if G.shape[0]:
            nz = G != 0.0
            if not (nz.sum(axis=1) == 1).all():
                raise SolverError(
                    "clip backend expects rows of G with exactly one nonzero (box rows), "
                    f"got nonzero counts {nz.sum(axis=1).tolist()}"
                )
            col = nz.argmax(axis=1)
            coef = G[np.arange(G.shape[0]), col]
            bound = h / coef
            for c_idx, a, b in zip(col.tolist(), coef.tolist(), bound.tolist(), strict=True):
                if a > 0:
                    ub[c_idx] = min(ub[c_idx], b)
                else:
                    lb[c_idx] = max(lb[c_idx], b)
        x = np.minimum(np.maximum(-q / d[0], lb), ub)
        status = QPStatus.INFEASIBLE if (lb > ub).any() else QPStatus.SOLVED
        return QPResult(x, status, 0)


QP_BACKENDS = ("hildreth", "piqp", "clip")


def make_qp_solver(name: str, **kwargs: Any) -> QPSolver:
    """Build a backend by name: ``"hildreth"``, ``"piqp"`` or ``"clip"``."""
    if name == "hildreth":
        return HildrethSolver(**kwargs)
    if name == "piqp":
        return PiqpSolver(**kwargs)
    if name == "clip":
        if kwargs:
            raise ControlError(f"clip backend takes no options, got {sorted(kwargs)}")
        return ClipSolver()
    raise ControlError(f"expected a QP backend in {QP_BACKENDS}, got {name!r}")
