r"""Kalman filter + constrained model predictive control (``KF-MPC`` of the ACC study).

:class:`KalmanMPC` acts on the estimate of the mode-aware Kalman filter of
:mod:`mjls.acc.kalman` as production ACC does: every 0.1 s a quadratic program over a 1 s
horizon with the acceleration range of the baselines, a jerk limit and a minimum-gap
constraint, solved with piqp; between solutions the command is held.
:class:`MPCParameters` holds the design numbers, :class:`SolveStats` counts and times the
solves.
"""

from __future__ import annotations

import time as _time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from .._validation import check_positive
from ..model import MarkovJumpSystem
from .kalman import KalmanController, shared_dynamics
from .model import DESIRED_GAP

__all__ = ["MPC_PARAMETERS", "KalmanMPC", "MPCParameters", "SolveStats"]


@dataclass(frozen=True)
class MPCParameters:
    """Design numbers of :class:`KalmanMPC`.

    Attributes
    ----------
    control_period : float
        Period of the QP solutions, s (production ACC runs at 10 Hz).
    horizon : int
        Prediction steps of ``control_period`` (10: one second ahead).
    jerk_limit : float
        Bound on ``|u_j - u_{j-1}| / control_period``, m/s^3: 5 m/s^3, the limit for
        automatic deceleration of ISO 15622 at low speed (the scenario's speeds are
        about 5 m/s).
    jerk_weight : float
        Weight ``r_J`` of the jerk in the cost, ``r_J ((u_j - u_{j-1}) / T_c)^2 T_c``.
    min_gap : float
        Smallest gap the predictions may reach, m (softened, see :class:`KalmanMPC`).
    slack_weights : (float, float)
        Linear and quadratic penalty on the gap violation ``s``: ``rho1 s + rho2 s^2``.
        ``rho1`` above the largest multiplier of the gap constraint makes the penalty
        exact: the slack is zero whenever the hard constraint can be met.
    jerk_slack_weights : (float, float)
        The same for the jerk limit's violation ``s_J`` (m/s^2 per control period).  A
        hundred times smaller than the gap's: comfort gives way to safety.  With a hard
        jerk limit the car cannot brake hard in time when the leader does (in a test with
        the leader braking at 4 m/s^2 for 1.5 s, a quarter of the paths collided).

    Examples
    --------
    The study's design looks one second ahead; solving every 0.2 s instead, the MPC
    holds each command over four samples of 0.05 s:

    >>> import dataclasses
    >>> from mjls.acc.controllers import ACCEL_LIMITS, LQ_WEIGHTS
    >>> from mjls.acc.kalman import filter_model
    >>> from mjls.acc.mpc import KalmanMPC, MPCParameters
    >>> p = MPCParameters()
    >>> print(f"{p.control_period * p.horizon:g} s ahead, jerk limit {p.jerk_limit:g} m/s^3")
    1 s ahead, jerk limit 5 m/s^3
    >>> slow = dataclasses.replace(p, control_period=0.2)
    >>> KalmanMPC(filter_model(), LQ_WEIGHTS, 0.05, ACCEL_LIMITS, params=slow).hold_steps
    4
    """

    control_period: float = 0.1
    horizon: int = 10
    jerk_limit: float = 5.0
    jerk_weight: float = 0.04
    min_gap: float = 2.0
    slack_weights: tuple[float, float] = (1e3, 1e2)
    jerk_slack_weights: tuple[float, float] = (10.0, 10.0)


#: The study's MPC design.
MPC_PARAMETERS = MPCParameters()


class SolveStats:
    """Counters and timings of the QP solves of :class:`KalmanMPC`.

    One object is shared by every copy of a controller (``copy.deepcopy`` returns it
    unchanged), so the totals of a whole :func:`mjls.simulate` run, whose chunks work on
    copies, accumulate here when the chunks run in this process.

    Attributes
    ----------
    decisions : int
        Path-steps at which a new command was computed.
    screened : int
        Of those, the ones the unconstrained solution settled (no QP needed).
    shortcuts : int
        Of the rest, the ones settled by the path's last active set (verified KKT
        conditions, no piqp call).
    solves : int
        piqp solves.
    solve_time : float
        Wall-clock seconds spent in piqp's ``update`` and ``solve``.
    max_solve_time : float
        Longest single ``update`` + ``solve``.
    iterations : int
        piqp iterations in total.
    failures : int
        Solves that did not end with status ``PIQP_SOLVED`` (the fallback command was
        used).
    decision_time : float
        Wall-clock seconds of all decisions (screening, solves, bookkeeping).

    Examples
    --------
    >>> from mjls.acc.mpc import SolveStats
    >>> SolveStats().summary()
    'no decisions'
    """

    def __init__(self) -> None:
        self.decisions = 0
        self.screened = 0
        self.shortcuts = 0
        self.solves = 0
        self.solve_time = 0.0
        self.max_solve_time = 0.0
        self.iterations = 0
        self.failures = 0
        self.decision_time = 0.0

    def __deepcopy__(self, memo: dict) -> SolveStats:
        return self

    def summary(self) -> str:
        """One line: solve time per QP and per decision, share of decisions needing a QP."""
        if not self.decisions:
            return "no decisions"
        per_solve = self.solve_time / self.solves * 1e6 if self.solves else float("nan")
        qps = self.decisions - self.screened
        return (f"{self.solves} piqp solves for {self.decisions} decisions "
                f"({qps / self.decisions:.1%} needed a QP, {self.shortcuts} of them settled "
                f"by the last active set): {per_solve:.0f} us per "
                f"solve (max {self.max_solve_time * 1e6:.0f} us, "
                f"{self.iterations / max(self.solves, 1):.1f} iterations), "
                f"{self.decision_time / self.decisions * 1e6:.1f} us per decision, "
                f"{self.failures} failures")


class _ActiveSets:
    """Exact shortcut for a QP whose active set is guessed: solve its KKT system, verify.

    For ``min 1/2 z^T P z + c^T z`` subject to ``lower <= C z <= upper`` (``P`` positive
    definite), a guessed set of rows held at a bound gives ``z`` and multipliers ``mu``
    from the linear KKT system ``P z + c + C_A^T mu = 0``, ``C_A z = d_A``.  If ``z`` meets
    every row, ``mu >= 0`` on rows at their upper bound and ``mu <= 0`` at their lower,
    and the residual is at rounding level, ``z`` is the QP's unique optimum (the KKT
    conditions are sufficient for a convex QP); otherwise the caller solves the QP.  Keys
    are tuples of ``+(r + 1)`` (row ``r`` at its upper bound) and ``-(r + 1)`` (lower).
    """

    #: Relative tolerance of the feasibility, sign and residual checks.
    TOL = 1e-9
    #: Condition number above which a guessed set's KKT matrix is not used.
    MAX_COND = 1e10
    #: Largest number of cached KKT inverses.
    CACHE = 512

    def __init__(self, P: np.ndarray, C: np.ndarray) -> None:
        self.P, self.C = P, C
        self._cache: dict[tuple[int, ...], tuple | None] = {}

    def _kkt(self, key: tuple[int, ...]) -> tuple | None:
        """Rows, sides, their constraint matrix and the KKT inverse of a key (cached)."""
        if key not in self._cache:
            if len(self._cache) >= self.CACHE:
                self._cache.clear()
            rows = np.array([abs(k) - 1 for k in key], dtype=int)
            side = np.array([1.0 if k > 0 else -1.0 for k in key])
            CA, nz, na = self.C[rows], self.P.shape[0], len(key)
            K = np.block([[self.P, CA.T], [CA, np.zeros((na, na))]])
            ok = 0 < na <= nz and np.linalg.cond(K) < self.MAX_COND
            self._cache[key] = (rows, side, CA, np.linalg.inv(K).T) if ok else None
        return self._cache[key]

    def solve(self, key: tuple[int, ...], c: np.ndarray, lower: np.ndarray,
              upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(z, verified)`` for k problems (rows of ``c``, ``lower``, ``upper``)."""
        kkt = self._kkt(key)
        if kkt is None:
            return np.zeros_like(c), np.zeros(c.shape[0], dtype=bool)
        rows, side, CA, inv_T = kkt
        d = np.where(side > 0, upper[:, rows], lower[:, rows])
        sol = np.hstack([-c, d]) @ inv_T
        nz = c.shape[1]
        z, mu = sol[:, :nz], sol[:, nz:]
        Cz = z @ self.C.T
        tol = self.TOL
        # Infinite bounds give infinite tolerances, never NaN (inf + inf = inf).
        feasible = ((Cz <= upper + tol * (1.0 + np.abs(upper)))
                    & (Cz >= lower - tol * (1.0 + np.abs(lower)))).all(axis=1)
        signs = (mu * side >= -tol * (1.0 + np.abs(mu).max(axis=1, keepdims=True))).all(axis=1)
        stationary = z @ self.P + c + mu @ CA
        resid = np.abs(stationary).max(axis=1) <= tol * (1.0 + np.abs(c).max(axis=1))
        return z, feasible & signs & resid

    @staticmethod
    def shifted(key: tuple[int, ...], horizon: int, blocks: int) -> tuple[int, ...]:
        """The key one step later in a receding horizon: row j of each block becomes j - 1.

        The first ``blocks`` blocks of ``horizon`` rows are indexed by the step ``j``; the
        row of step 0 leaves, the last step's stays active as well; later rows keep theirs.
        """
        out = set()
        for k in key:
            r, sign = abs(k) - 1, 1 if k > 0 else -1
            if r >= blocks * horizon:
                out.add(k)
                continue
            block, j = divmod(r, horizon)
            if j > 0:
                out.add(sign * (block * horizon + j))        # row j - 1, as +(r + 1)
            if j == horizon - 1:
                out.add(k)
        return tuple(sorted(out, key=abs))

    @staticmethod
    def key_of(result: Any, tol: float = 1e-7) -> tuple[int, ...]:
        """The active set of a piqp solution: rows, then bounds, with a positive multiplier."""
        up = np.concatenate((result.z_u, result.z_bu))
        lo = np.concatenate((result.z_l, result.z_bl))
        index = np.arange(1, up.size + 1)
        key = np.concatenate((index[up > tol], -index[lo > tol]))
        return tuple(key[np.argsort(np.abs(key), kind="stable")].tolist())


class KalmanMPC(KalmanController):
    r"""Kalman filter + constrained MPC solved with piqp (dense condensed QP, one per path).

    Every ``control_period`` (a multiple ``k`` of the sample period; the command is held
    over the ``k`` samples in between) the controller solves, for every path, with
    :math:`\hat x_0 = \hat x_{k|k}` and the last command :math:`u_{-1}`,

    .. math::

        \min_{x, u, s, s_J}\; \sum_{j=0}^{N-1} \left(x_j^T Q x_j + u_j^T R u_j
            + r_J \frac{(u_j - u_{j-1})^2}{T_c^2}\right) T_c + x_N^T P_f x_N
            + \rho_1 s + \rho_2 s^2 + \sigma_1 s_J + \sigma_2 s_J^2

    subject to :math:`x_{j+1} = \Phi x_j + \Gamma u_j` (the model sampled at
    :math:`T_c`, leader acceleration predicted as zero), :math:`x_0 = \hat x_0`,

    * the acceleration range :math:`a_{min} \le u_j \le a_{max}` (hard: a physical limit),
    * the minimum gap :math:`5 - x_{1,j} \ge g_{min} - s`, :math:`j = 1..N` (soft),
    * the jerk limit :math:`|u_j - u_{j-1}| \le J T_c + s_J`, :math:`j = 0..N-1` (soft,
      with a hundred times cheaper violation than the gap's: comfort yields to safety),
    * :math:`s, s_J \ge 0`.

    :math:`P_f` solves the discrete algebraic Riccati equation of the sampled model with
    weights :math:`Q T_c, R T_c`, so without active constraints and with :math:`r_J = 0`
    the MPC is the sampled LQR.

    **Infeasibility.**  With hard constraints the QP could be infeasible: the estimate may
    already be too close, or braking within the jerk limit may not keep the gap.  The gap
    and jerk constraints are therefore soft, each with one slack (the largest violation
    over the horizon) and a penalty whose linear part makes it exact (the slack is zero
    whenever the hard constraint can be met and its multiplier is below the linear
    weight).  The acceleration range can always be met (the previous command lies in it),
    so the QP is feasible for every estimate.

    **The QP** is condensed: the states are eliminated through the predictions
    :math:`X = S_x \hat x_0 + S_u u` (:attr:`prediction`), leaving the inputs of the
    horizon and the two slacks as variables (``N + 2`` of them, dense Hessian ``P``,
    ``3 N`` inequality rows ``h_l <= G z <= h_u`` and bounds), built once.  Each solve
    changes only vectors: the linear cost (the estimate enters through
    :math:`2 S_u^T \bar Q S_x \hat x_0`, :math:`u_{-1}` through the jerk term of
    :math:`u_0`), the gap rows' bounds (shifted by the free response :math:`S_x \hat x_0`)
    and the jerk bounds of the first input.  Each path has its own ``piqp.DenseSolver``,
    set up on first use; later solves re-use its scaling and allocations and change only
    those vectors (piqp 0.7 does not take an initial iterate, so this is the warm start it
    offers).  On this small problem the dense condensed form is about 1.3 times faster per
    decision than the sparse one with the states kept (``benchmarks/bench_mpc.py
    --compare``).

    **Screening.**  Before calling piqp, the controller computes the unconstrained
    solution for all paths at once (a precomputed linear map of :math:`\hat x_0` and
    :math:`u_{-1}`).  If it satisfies every constraint with zero slacks it is the QP's
    solution (the KKT conditions hold with zero multipliers on the inequalities and the
    multipliers :math:`\rho_1, \sigma_1 > 0` on :math:`s, s_J \ge 0`), and piqp is not
    called for that path.  ``screen=False`` solves every QP.

    **Active-set shortcut.**  Consecutive decisions of a path often have the same active
    constraints, or the same ones one step earlier in the receding horizon.  The rows and
    bounds with a positive multiplier at the path's last piqp solution, as they are and
    then shifted by one step, are taken as guesses; the KKT system of the QP with those held
    at their bounds is one small linear solve (its inverse is cached per active set and
    applied to every path sharing it).  The result is kept only when it meets every
    constraint, its multipliers have the right signs and its stationarity residual is at
    rounding level (relative ``1e-9``): then it is the QP's unique optimum, more accurate
    than an interior-point solution.  Otherwise piqp solves the QP and its active set
    becomes the path's next guess.  About six in ten QPs of the study are settled so.

    **A failed solve** (status other than ``PIQP_SOLVED``) is counted in :attr:`stats` and
    replaced by the unconstrained command clipped to the first step's acceleration and
    jerk range.

    Parameters
    ----------
    model, sample_period
        As in :class:`~mjls.acc.kalman.KalmanController`.
    weights : (array_like, array_like)
        ``(Q, R)`` of the cost (the study's LQ weights).
    accel_limits : (float, float)
        ``(a_min, a_max)`` in m/s^2.
    params : MPCParameters, optional
        Horizon, period, jerk limit, minimum gap and slack weights (default
        :data:`MPC_PARAMETERS`).
    screen : bool
        Skip piqp when the unconstrained solution is feasible (exact; default True).
    shortcut : bool
        Before calling piqp, try the path's last active set and keep its solution when
        the KKT conditions verify it (exact; default True).
    **kwargs
        As in :class:`~mjls.acc.kalman.KalmanController`.

    Attributes
    ----------
    stats : SolveStats
    prediction : (ndarray, ndarray)
        ``(S_x, S_u)``: the stacked predicted states ``x_1 .. x_N`` are
        ``S_x x_0 + S_u u``.

    Raises
    ------
    ValueError
        If ``control_period`` is not a multiple of ``sample_period``, or the limits are
        inconsistent.
    ImportError
        If piqp is not installed (``pip install 'mjls[lmi]'``).

    Examples
    --------
    >>> import numpy as np
    >>> from mjls.acc.kalman import filter_model
    >>> from mjls.acc.mpc import KalmanMPC
    >>> mpc = KalmanMPC(filter_model(), (np.eye(2), [[1 / 9]]), 0.05, (-8.0, 3.0))
    >>> mpc.hold_steps, mpc.params.horizon
    (2, 10)
    >>> mpc.reset(1, np.random.default_rng(0))
    >>> u = mpc.solve_paths(np.array([[-5.0, -4.0]]), np.array([0.0]))
    >>> print(f"{u[0, 0]:.2f}")  # 10 m behind: the soft jerk bound (0.5 per period) yields
    0.90
    """

    def __init__(self, model: MarkovJumpSystem, weights: tuple[Any, Any],
                 sample_period: float, accel_limits: tuple[float, float], *,
                 params: MPCParameters | None = None, screen: bool = True,
                 shortcut: bool = True, **kwargs: Any) -> None:
        import piqp  # noqa: F401  (fail early with a clear message if it is missing)

        super().__init__(model, sample_period, **kwargs)
        self.params = p = MPC_PARAMETERS if params is None else params
        Tc = check_positive(p.control_period, "params.control_period")
        ratio = Tc / self.sample_period
        self.hold_steps = round(ratio)
        if self.hold_steps < 1 or abs(ratio - self.hold_steps) > 1e-9 * ratio:
            raise ValueError(
                f"params.control_period ({Tc} s) must be a multiple of sample_period "
                f"({self.sample_period} s)")
        if isinstance(p.horizon, bool) or not isinstance(p.horizon, (int, np.integer)) \
                or p.horizon < 1:
            raise ValueError(f"params.horizon must be a positive integer, got {p.horizon!r}")
        a_min, a_max = (float(v) for v in accel_limits)
        if not a_min < 0 < a_max:
            raise ValueError(f"accel_limits must satisfy a_min < 0 < a_max, got {accel_limits}")
        check_positive(p.jerk_limit, "params.jerk_limit")
        check_positive(p.min_gap, "params.min_gap", allow_zero=True)
        self._slack_weights = tuple(
            tuple(check_positive(w, f"params.{name}") for w in weights)
            for name, weights in (("slack_weights", p.slack_weights),
                                  ("jerk_slack_weights", p.jerk_slack_weights)))
        shared_dynamics(model, "KalmanMPC")
        if model.nstates != 2 or model.ninputs != 1:
            raise ValueError("KalmanMPC is written for the ACC model (2 states, 1 input)")
        self.accel_limits = (a_min, a_max)
        self.weights = tuple(np.atleast_2d(np.asarray(w, dtype=float)) for w in weights)
        self.screen = bool(screen)
        self.shortcut = bool(shortcut)
        self.stats = SolveStats()
        self._build(Tc)
        self._solvers: list = []
        self._keys: list[tuple[int, ...]] = []
        self._u = np.zeros((0, 1))
        self._count = 0

    # -- the QP, built once ---------------------------------------------------------------
    def _build(self, Tc: float) -> None:
        A, B = shared_dynamics(self.model, "KalmanMPC")
        N, n = self.params.horizon, A.shape[0]
        F = scipy.linalg.expm(np.block([[A, B], [np.zeros((1, n + 1))]]) * Tc)
        Phi, Gam = F[:n, :n], F[:n, n:]
        Qw, Rw = self.weights[0] * Tc, self.weights[1] * Tc
        Pf = scipy.linalg.solve_discrete_are(Phi, Gam, Qw, Rw)
        self.Phi, self.Gamma, self.terminal = Phi, Gam, Pf
        # Predicted states X = Sx x0 + Su u (x_1 .. x_N stacked).
        Sx = np.vstack([np.linalg.matrix_power(Phi, j + 1) for j in range(N)])
        Su = np.zeros((n * N, N))
        for j in range(N):
            for i in range(j + 1):
                Su[j * n:(j + 1) * n, i] = (np.linalg.matrix_power(Phi, j - i) @ Gam)[:, 0]
        self.prediction = (Sx, Su)
        (g1, g2), (j1, j2) = self._slack_weights
        wj = self.params.jerk_weight / Tc
        jerk = np.eye(N) - np.eye(N, k=-1)
        Qbar = scipy.linalg.block_diag(*([Qw] * (N - 1) + [Pf]))
        Hc = Su.T @ Qbar @ Su + np.kron(np.eye(N), Rw) + wj * (jerk.T @ jerk)
        # Cost 1/2 z^T P z + c^T z with z = [u_0 .. u_{N-1}, s_gap, s_jerk]; the estimate
        # enters c through 2 Su^T Qbar Sx x0, and u_{-1} through -2 wj u_{-1} u_0.
        self._P = np.asfortranarray(scipy.linalg.block_diag(2.0 * Hc, np.diag([2 * g2, 2 * j2])))
        self._c = np.zeros(N + 2)
        self._c[-2:] = g1, j1
        self._c_x = 2.0 * Su.T @ Qbar @ Sx
        self._c_uprev = -2.0 * wj
        # Rows: gap x1_j - s_gap <= 5 - g_min (x1_j = Sx1 x0 + Su1 u), then the jerk
        # u_j - u_{j-1} -/+ s_jerk within +/- J Tc (u_{-1} moves into the bounds of j = 0).
        col, zero = np.ones((N, 1)), np.zeros((N, 1))
        self._ineq = np.asfortranarray(np.vstack([
            np.hstack([Su[0::n], -col, zero]),
            np.hstack([jerk, zero, -col]),
            np.hstack([jerk, zero, col])]))
        self._ineq_x = np.vstack([Sx[0::n], np.zeros((2 * N, n))])
        x1_max = DESIRED_GAP - self.params.min_gap
        dj = self.params.jerk_limit * Tc
        self._hl = np.concatenate([np.full(2 * N, -np.inf), np.full(N, -dj)])
        self._hu = np.concatenate([np.full(N, x1_max), np.full(N, dj), np.full(N, np.inf)])
        a_min, a_max = self.accel_limits
        self._xl = np.concatenate([np.full(N, a_min), [0.0, 0.0]])
        self._xu = np.concatenate([np.full(N, a_max), [np.inf, np.inf]])
        # Unconstrained solution u = L x0 + M u_prev, for the screening.
        self._L = -np.linalg.solve(Hc, Su.T @ Qbar @ Sx)
        self._M = np.linalg.solve(Hc, wj * np.eye(N, 1))
        self._Sx1 = Sx[0::n]
        self._Su1 = Su[0::n]
        self._x1_max, self._dj = x1_max, dj
        self._active = _ActiveSets(self._P, np.vstack([self._ineq, np.eye(N + 2)]))

    def __getstate__(self) -> dict:
        # piqp solver objects cannot be copied or pickled; a copy makes its own after reset.
        state = self.__dict__.copy()
        state["_solvers"] = [None] * len(self._solvers)
        return state

    def reset(self, n_paths: int, rng: np.random.Generator) -> None:
        """A fresh filter, zero last command, and no solver objects yet (made on demand)."""
        super().reset(n_paths, rng)
        self._solvers = [None] * n_paths
        self._keys = [()] * n_paths
        self._u = np.zeros((n_paths, 1))
        self._count = 0

    def _solver(self, k: int):
        if self._solvers[k] is None:
            import piqp

            solver = piqp.DenseSolver()
            solver.settings.preconditioner_reuse_on_update = True
            solver.setup(self._P, self._c, None, None, self._ineq, self._hl, self._hu,
                         self._xl, self._xu)
            self._solvers[k] = solver
        return self._solvers[k]

    def solve_paths(self, xhat: np.ndarray, u_prev: np.ndarray,
                    paths: Sequence[int] | None = None) -> np.ndarray:
        """First input of the MPC solution for each path (after :meth:`reset`).

        Parameters
        ----------
        xhat : ndarray, shape (k, 2)
            Current estimates.
        u_prev : ndarray, shape (k,)
            Last commands.
        paths : sequence of int, optional
            Which paths' solver objects to use (default ``0..k-1``).

        Returns
        -------
        ndarray, shape (k, 1)
        """
        import piqp

        tick = _time.perf_counter()
        stats = self.stats
        xhat = np.asarray(xhat, dtype=float)
        u_prev = np.asarray(u_prev, dtype=float)
        paths = range(xhat.shape[0]) if paths is None else paths
        U = xhat @ self._L.T + u_prev[:, None] * self._M.T
        a_min, a_max = self.accel_limits
        lo = np.maximum(a_min, u_prev - self._dj)
        hi = np.minimum(a_max, u_prev + self._dj)
        out = U[:, :1].copy()
        if self.screen:
            x1 = xhat @ self._Sx1.T + U @ self._Su1.T
            du = np.diff(U, axis=1)
            ok = ((U >= a_min).all(1) & (U <= a_max).all(1) & (U[:, 0] >= lo)
                  & (U[:, 0] <= hi) & (np.abs(du) <= self._dj).all(1)
                  & (x1 <= self._x1_max).all(1))
        else:
            ok = np.zeros(xhat.shape[0], dtype=bool)
        stats.decisions += xhat.shape[0]
        stats.screened += int(ok.sum())
        rows = np.flatnonzero(~ok)
        c, hl, hu = self._qp_vectors(xhat[rows], u_prev[rows])
        todo = self._shortcut(rows, paths, c, hl, hu, out) if self.shortcut else rows
        index = {row: j for j, row in enumerate(rows)}
        for row in todo:
            j = index[row]
            solver = self._solver(paths[row])
            start = _time.perf_counter()
            solver.update(c=c[j], h_l=hl[j], h_u=hu[j])
            status = solver.solve()
            spent = _time.perf_counter() - start
            stats.solves += 1
            stats.solve_time += spent
            stats.max_solve_time = max(stats.max_solve_time, spent)
            stats.iterations += solver.result.info.iter
            if status == piqp.PIQP_SOLVED:
                out[row, 0] = solver.result.x[0]
                self._keys[paths[row]] = _ActiveSets.key_of(solver.result)
            else:
                stats.failures += 1
                out[row, 0] = np.clip(U[row, 0], lo[row], hi[row])
                self._keys[paths[row]] = ()
        stats.decision_time += _time.perf_counter() - tick
        return out

    def _qp_vectors(self, xhat: np.ndarray, u_prev: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Linear cost and row bounds of each path's QP, all at once.

        The estimate enters the cost and, through its free response, the gap rows' bounds;
        u_{-1} enters the cost of u_0 and the bounds of the first jerk rows.
        """
        N = self.params.horizon
        c = np.tile(self._c, (xhat.shape[0], 1))
        c[:, :N] = xhat @ self._c_x.T
        c[:, 0] += self._c_uprev * u_prev
        shift = xhat @ self._ineq_x.T
        hl, hu = self._hl - shift, self._hu - shift
        hu[:, N] = u_prev + self._dj
        hl[:, 2 * N] = u_prev - self._dj
        return c, hl, hu

    def _shortcut(self, rows: np.ndarray, paths: Sequence[int], c: np.ndarray,
                  hl: np.ndarray, hu: np.ndarray, out: np.ndarray) -> list[int]:
        """Settle the QPs whose path's last active set, as it was or one step on in the
        horizon, is optimal; return the rows left for piqp."""
        N, k = self.params.horizon, rows.size
        lower_all = np.hstack([hl, np.broadcast_to(self._xl, (k, self._xl.size))])
        upper_all = np.hstack([hu, np.broadcast_to(self._xu, (k, self._xu.size))])
        left = list(range(k))
        for shift in (False, True):
            groups: dict[tuple[int, ...], list[int]] = {}
            for j in left:
                key = self._keys[paths[rows[j]]]
                groups.setdefault(_ActiveSets.shifted(key, N, 4) if shift else key,
                                  []).append(j)
            left = []
            for key, js in groups.items():
                z, verified = self._active.solve(key, c[js], lower_all[js], upper_all[js])
                for j, z_j, good in zip(js, z, verified, strict=True):
                    if good:
                        out[rows[j], 0] = z_j[0]
                        self._keys[paths[rows[j]]] = key
                    else:
                        left.append(j)
                self.stats.shortcuts += int(verified.sum())
        return sorted(int(rows[j]) for j in left)

    def describe(self) -> str:
        """The MPC's design and the filter in one line."""
        p = self.params
        return (f"MPC every {p.control_period:g} s, horizon {p.horizon}, u in "
                f"{list(self.accel_limits)} m/s^2, soft jerk limit {p.jerk_limit:g} m/s^3 "
                f"(weight {p.jerk_weight:g}), soft min gap {p.min_gap:g} m, piqp; "
                + super().describe())

    def act(self, t: float, xhat: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """A new command every ``hold_steps`` samples, the held one in between."""
        if self._count % self.hold_steps == 0:
            self._u = self.solve_paths(xhat, self._u[:, 0])
        self._count += 1
        return self._u.copy()
