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
import scipy.sparse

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
        return (f"{self.solves} piqp solves for {self.decisions} decisions "
                f"({self.solves / self.decisions:.1%} needed a QP): {per_solve:.0f} us per "
                f"solve (max {self.max_solve_time * 1e6:.0f} us, "
                f"{self.iterations / max(self.solves, 1):.1f} iterations), "
                f"{self.decision_time / self.decisions * 1e6:.1f} us per decision, "
                f"{self.failures} failures")


class KalmanMPC(KalmanController):
    r"""Kalman filter + constrained MPC solved with piqp (sparse QP, one solver per path).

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

    **The QP** has the states and inputs of the horizon and the two slacks as variables
    (sparse dynamics equalities ``A z = b``, banded inequalities ``h_l <= G z <= h_u`` and
    bounds), built once.  Each solve changes only vectors: ``b`` (the estimate enters its
    first block), the jerk bounds of the first input and its linear cost (both depend on
    :math:`u_{-1}`).  Each path has its own ``piqp.SparseSolver``, set up on first use;
    later solves re-use its symbolic factorisation, scaling and allocations and change only
    those vectors (piqp 0.7 does not take an initial iterate, so this is the warm start it
    offers).

    **Screening.**  Before calling piqp, the controller computes the unconstrained
    solution for all paths at once (a precomputed linear map of :math:`\hat x_0` and
    :math:`u_{-1}`).  If it satisfies every constraint with zero slacks it is the QP's
    solution (the KKT conditions hold with zero multipliers on the inequalities and the
    multipliers :math:`\rho_1, \sigma_1 > 0` on :math:`s, s_J \ge 0`), and piqp is not
    called for that path.  ``screen=False`` solves every QP.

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
    **kwargs
        As in :class:`~mjls.acc.kalman.KalmanController`.

    Attributes
    ----------
    stats : SolveStats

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
                 **kwargs: Any) -> None:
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
        self.stats = SolveStats()
        self._build(Tc)
        self._solvers: list = []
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
        nx, nu = n * N, N
        nz = nx + nu + 2
        self._nx = nx
        sp = scipy.sparse
        (g1, g2), (j1, j2) = self._slack_weights
        # Cost 1/2 z^T H z + c^T z with z = [x_1 .. x_N, u_0 .. u_{N-1}, s_gap, s_jerk].
        wj = self.params.jerk_weight / Tc
        jerk = sp.eye(N) - sp.eye(N, k=-1)
        Hu = sp.kron(sp.eye(N), Rw) + wj * (jerk.T @ jerk)
        H = sp.block_diag([sp.kron(sp.eye(N - 1), Qw), Pf, Hu, sp.diags([g2, j2])]) * 2.0
        self._H = sp.triu(H, format="csc")
        self._c = np.zeros(nz)
        self._c[-2:] = g1, j1
        # The jerk cost of u_0 against u_{-1} adds -2 wj u_{-1} u_0 to the cost.
        self._c_uprev = -2.0 * wj
        # Dynamics x_{j+1} - Phi x_j - Gamma u_j = 0; the estimate enters b[:n].
        Aeq = (sp.kron(sp.eye(N), sp.eye(n)) - sp.kron(sp.eye(N, k=-1), Phi))
        Aeq = sp.hstack([Aeq, -sp.kron(sp.eye(N), Gam), sp.csc_matrix((nx, 2))])
        self._Aeq = Aeq.tocsc()
        self._b = np.zeros(nx)
        # Gap rows x1_j - s_gap <= 5 - g_min; jerk rows u_j - u_{j-1} -/+ s_jerk within
        # +/- J Tc (u_{-1} moves into the bounds of the rows of j = 0).
        pick_x1 = sp.kron(sp.eye(N), np.eye(1, n))
        col = np.ones((N, 1))
        zx, zu = sp.csc_matrix((N, nx)), sp.csc_matrix((N, nu))
        gap_rows = sp.hstack([pick_x1, zu, -col, 0 * col])
        jerk_up = sp.hstack([zx, jerk, 0 * col, -col])
        jerk_down = sp.hstack([zx, jerk, 0 * col, col])
        self._G_ineq = sp.vstack([gap_rows, jerk_up, jerk_down]).tocsc()
        x1_max = DESIRED_GAP - self.params.min_gap
        dj = self.params.jerk_limit * Tc
        self._hl = np.concatenate([np.full(2 * N, -np.inf), np.full(N, -dj)])
        self._hu = np.concatenate([np.full(N, x1_max), np.full(N, dj), np.full(N, np.inf)])
        a_min, a_max = self.accel_limits
        self._xl = np.concatenate([np.full(nx, -np.inf), np.full(nu, a_min), [0.0, 0.0]])
        self._xu = np.concatenate([np.full(nx, np.inf), np.full(nu, a_max), [np.inf, np.inf]])
        # Unconstrained solution u = L x0 + M u_prev and predicted states X = Sx x0 + Su u.
        Sx = np.vstack([np.linalg.matrix_power(Phi, j + 1) for j in range(N)])
        Su = np.zeros((nx, nu))
        for j in range(N):
            for i in range(j + 1):
                Su[j * n:(j + 1) * n, i] = (np.linalg.matrix_power(Phi, j - i) @ Gam)[:, 0]
        Qbar = scipy.linalg.block_diag(*([Qw] * (N - 1) + [Pf]))
        Hc = Su.T @ Qbar @ Su + Hu.toarray()
        self._L = -np.linalg.solve(Hc, Su.T @ Qbar @ Sx)
        self._M = np.linalg.solve(Hc, wj * np.eye(N, 1))
        self._Sx1 = Sx[0::n]
        self._Su1 = Su[0::n]
        self._x1_max, self._dj = x1_max, dj

    def __getstate__(self) -> dict:
        # piqp solver objects cannot be copied or pickled; a copy makes its own after reset.
        state = self.__dict__.copy()
        state["_solvers"] = [None] * len(self._solvers)
        return state

    def reset(self, n_paths: int, rng: np.random.Generator) -> None:
        """A fresh filter, zero last command, and no solver objects yet (made on demand)."""
        super().reset(n_paths, rng)
        self._solvers = [None] * n_paths
        self._u = np.zeros((n_paths, 1))
        self._count = 0

    def _solver(self, k: int):
        if self._solvers[k] is None:
            import piqp

            solver = piqp.SparseSolver()
            solver.settings.preconditioner_reuse_on_update = True
            solver.setup(self._H, self._c, self._Aeq, self._b, self._G_ineq, self._hl, self._hu,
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
        n = xhat.shape[1]
        N = self.params.horizon
        b, c, hl, hu = self._b, self._c.copy(), self._hl.copy(), self._hu.copy()
        iu0 = self._nx
        for row in np.flatnonzero(~ok):
            solver = self._solver(paths[row])
            b[:n] = self.Phi @ xhat[row]
            hu[N] = u_prev[row] + self._dj
            hl[2 * N] = u_prev[row] - self._dj
            c[iu0] = self._c_uprev * u_prev[row]
            start = _time.perf_counter()
            solver.update(c=c, b=b, h_l=hl, h_u=hu)
            status = solver.solve()
            spent = _time.perf_counter() - start
            stats.solves += 1
            stats.solve_time += spent
            stats.max_solve_time = max(stats.max_solve_time, spent)
            stats.iterations += solver.result.info.iter
            if status == piqp.PIQP_SOLVED:
                out[row, 0] = solver.result.x[self._nx]
            else:
                stats.failures += 1
                out[row, 0] = np.clip(U[row, 0], lo[row], hi[row])
        stats.decision_time += _time.perf_counter() - tick
        return out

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
