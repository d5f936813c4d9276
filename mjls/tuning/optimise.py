r"""Structured static gains optimised on the exact closed-loop criterion, then verified.

**H2** (``criterion="h2"``).  The objective is the logarithm of the exact stationary cost
:math:`J(K(\theta))` of ``mjls.tuning.cost`` (measurement noise through the gain
included), minimised over the structure's parameters :math:`\theta` by BFGS
(``scipy.optimize.minimize``) with the exact gradient (one adjoint coupled Lyapunov solve
per evaluation, mapped to :math:`\theta` by the structure's adjoint).  The logarithm makes
the objective independent of the units of the weights.  A point that is not mean-square
stable has cost ``inf``, so the line search backs off from it; since the cost grows without
bound towards the stability boundary whenever the noise excites the unstable direction,
the iterates stay inside.  The problem is not convex (the set of stabilising structured
gains need not even be connected), so the result is a local optimum: several starts are
run and the best verified one is returned.

**Robust** (``generators=``).  The worst cost over the generators is a maximum of smooth
functions; it is replaced by the power mean :math:`(\sum_g J_g^{\,p})^{1/p}`,
:math:`p =` :data:`POWER`, smooth and above the maximum by at most the factor
:math:`G^{1/p}` (1.6 % for 4 generators); its gradient weights the vertices' gradients by
their share.  The reported norm is the exact worst one.

**Decay rate** (``decay=alpha``).  The constraint "mean-square abscissa at most
:math:`-\alpha`" (as the decay rate of the paper's PGC design; discrete time: radius at
most :math:`e^{-\alpha}`) enters as the barrier :math:`\mu\,b(K)` of ``mjls.tuning.cost``
added to :math:`J`, with :math:`\mu =` :data:`BARRIER_WEIGHT` :math:`J/b` at the start: the
iterates never leave the constraint set, at the price of a design slightly inside it.

**H-infinity** (``criterion="hinf"``).  The norm is a maximum over frequencies and
disturbances, not differentiable where the worst case switches, and :func:`mjls.hinf_norm`
gives a certified bracket but no gradient.  So the gains are first tuned on the smooth H2
cost of the same loop (white noise in the disturbance channels: a surrogate that penalises
every direction the disturbance can excite), and that design is then polished by
Nelder-Mead, a derivative-free method that tolerates the kinks, with a budget of
``hinf_evaluations`` trial points.  A trial point is ranked by a certified upper value of
its norm from coupled Riccati level tests alone (``mjls.tuning.upper``, to the relative
accuracy :data:`SEARCH_RTOL`), which needs none of the explicit disturbances that make up
most of the cost of :func:`mjls.hinf_norm`.  A trial point whose evaluation fails
numerically counts as ``inf`` (the search moves on; nothing is proven there).  Only the end
point is certified by :func:`mjls.hinf_norm` at its own ``rtol``; should that solve fail, the
H2 design it started from is certified instead, and without a successful certificate no
gains are returned.  The search is local and without a convergence guarantee: what is
returned is the certified value of the point found, never below what the analysis proves.

**Starts.**  ``initial`` if given; else, on the design plant, the mode-observed LQ gains of
:func:`mjls.lqr` mapped onto the measurements by least squares (:math:`K_i C_i \approx
K^{\mathrm{LQ}}_i`), also with the control weight scaled by :data:`LQR_SCALES`, the
gains of :func:`mjls.h2_synthesis` when its SDP succeeds, and the zero gain; each
projected onto the structure (:meth:`GainStructure.from_gains`).  The stabilising ones
are ranked by cost, the best is run, and ``restarts`` seeded random perturbations of it
are run as well.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.optimize
import scipy.special

from .._validation import as_mode_stack, check_int, check_measurement, check_option, check_positive
from ..exceptions import InfeasibleError, SolverError
from ..h2 import h2_norm
from ..hinf import hinf_norm
from ..model import MarkovJumpSystem, check_system
from ..moments import ms_stability
from .problem import TuneProblem
from .result import TuneResult
from .structure import GainStructure
from .upper import upper_value

__all__ = ["tune"]

#: Exponent of the power mean that smooths the worst cost over several generators.
POWER = 64.0

#: Weight of the decay-rate barrier relative to the cost at the start.
BARRIER_WEIGHT = 1e-3

#: Default number of seeded random restarts around the best start.
RESTARTS = 2

#: Relative size of the random perturbation of a restart.
RESTART_SCALE = 0.3

#: Default iteration limit of one BFGS run, and its gradient tolerance (on the log cost).
MAXITER = 400
GTOL = 1e-8

#: Factors on the control weight of the LQ starts: slower LQ gains lose less when the
#: measurements miss part of the state, so one of them often stabilises where the LQ
#: optimum mapped onto the measurements does not.
LQR_SCALES = (1.0, 10.0, 100.0, 1000.0)

#: Default number of trial points of the H-infinity polish.
HINF_EVALUATIONS = 60

#: Relative accuracy of the certified upper values that rank the polish's trial points.
SEARCH_RTOL = 1e-2

#: Failures of a numerical evaluation at one point: nothing is proven there.  An
#: InfeasibleError raised while evaluating a loop already found mean-square stable (whose
#: norm is finite) is one of them.
NUMERICAL_FAILURES = (SolverError, InfeasibleError, np.linalg.LinAlgError, ArithmeticError)


class _Objective:
    """Log of the smoothed worst cost (plus decay barrier) and its gradient in theta."""

    def __init__(self, problem: TuneProblem, structure: GainStructure, decay: float | None):
        self.costs, self.structure, self.decay = problem.costs, structure, decay
        self.mu = 0.0
        self.last: tuple[bytes, float] | None = None

    def worst(self, theta: np.ndarray) -> float:
        """The exact worst cost J (no barrier, no smoothing); inf if any loop is unstable."""
        K = self.structure.gains(theta)
        return max(c.evaluate(K, gradient=False, decay=self.decay).cost for c in self.costs)

    def calibrate(self, theta: np.ndarray) -> None:
        if self.decay is None:
            return
        K = self.structure.gains(theta)
        evs = [c.evaluate(K, gradient=False, decay=self.decay) for c in self.costs]
        self.mu = BARRIER_WEIGHT * max(e.cost for e in evs) / max(e.barrier for e in evs)

    def __call__(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        K = self.structure.gains(theta)
        evs = [c.evaluate(K, gradient=True, decay=self.decay) for c in self.costs]
        if any(not math.isfinite(e.cost) for e in evs):
            return math.inf, np.zeros_like(theta)
        total = np.array([e.cost + self.mu * e.barrier for e in evs])
        logs = np.log(total)
        grads = [(e.gradient + (self.mu * e.barrier_gradient if self.mu else 0.0)) / t
                 for e, t in zip(evs, total, strict=True)]
        if len(evs) == 1:
            value, grad = float(logs[0]), grads[0]
        else:
            value = float(scipy.special.logsumexp(POWER * logs) / POWER)
            share = scipy.special.softmax(POWER * logs)
            grad = sum(w * g for w, g in zip(share, grads, strict=True))
        self.last = (theta.tobytes(), max(e.cost for e in evs))
        return value, self.structure.project(grad)

    def recorded(self, theta: np.ndarray) -> float:
        if self.last is not None and self.last[0] == theta.tobytes():
            return self.last[1]
        return self.worst(theta)


def _run_bfgs(objective: _Objective, theta0: np.ndarray, maxiter: int):
    """One BFGS run from theta0; returns (theta, history of the root cost, iterations)."""
    objective.calibrate(theta0)
    history = [math.sqrt(objective.worst(theta0))]

    def record(xk: np.ndarray) -> None:
        history.append(math.sqrt(objective.recorded(xk)))

    with np.errstate(all="ignore"):
        res = scipy.optimize.minimize(objective, theta0, jac=True, method="BFGS",
                                      callback=record,
                                      options={"maxiter": maxiter, "gtol": GTOL})
    theta = res.x if objective.worst(res.x) <= objective.worst(theta0) else theta0
    return theta, np.array(history), int(res.nit)


def _candidates(problem: TuneProblem) -> list[tuple[str, np.ndarray | None, str]]:
    """Existing designs on the nominal plant: (name, per-mode gains or None, why not)."""
    from ..norm_synthesis import h2_synthesis
    from ..riccati import lqr

    plant = problem.mode_plants[0]
    out: list[tuple[str, np.ndarray | None, str]] = []
    T = lambda M: np.swapaxes(M, 1, 2)  # noqa: E731
    Qw, Rw = T(problem.Cz) @ problem.Cz, T(problem.Du) @ problem.Du
    name = "lqr" if problem.feedback == "state" else "lqr through the measurements"
    for scale in LQR_SCALES:
        label = name if scale == 1 else f"{name}, control weight x{scale:g}"
        try:
            Kx = np.stack(lqr(plant, Qw, scale * Rw).gains)
        except (InfeasibleError, ValueError, np.linalg.LinAlgError, RuntimeError) as err:
            out.append((label, None, _first_words(err)))
            continue
        out.append((label, Kx if problem.feedback == "state"
                    else Kx @ np.linalg.pinv(plant.stacked.C), ""))
    W = plant.stacked.process_noise
    if W.shape[2]:             # its criterion needs a noise input besides the measurements
        try:
            res = h2_synthesis(plant, feedback=problem.feedback, input=W, output=problem.Cz,
                               control_weight=problem.Du)
            out.append(("h2_synthesis", np.stack(res.gains), ""))
        except (InfeasibleError, SolverError, ImportError, ValueError,
                np.linalg.LinAlgError, ArithmeticError) as err:
            out.append(("h2_synthesis", None, _first_words(err)))
    out.append(("zero gain", np.zeros((plant.nmodes, *problem.gain_shape)), ""))
    return out


def _first_words(err: Exception, limit: int = 90) -> str:
    text = str(err).split("\n")[0]
    return text if len(text) <= limit else text[:limit].rsplit(" ", 1)[0] + " ..."


def _starts(problem: TuneProblem, structure: GainStructure, objective: _Objective,
            initial: Any) -> list[tuple[str, np.ndarray, float]]:
    """Every start tried, as (name, theta, worst cost), the stabilising first, best first."""
    if initial is not None:
        stack = as_mode_stack(initial, "initial", structure.ngains, structure.shape)
        tried = [("initial", structure.from_gains(np.asarray(stack)[structure.index]), "")]
    else:
        tried = [(name, None if K is None else structure.from_gains(problem.expand(K)), why)
                 for name, K, why in _candidates(problem)]
    out = []
    for name, theta, why in tried:
        cost = math.inf if theta is None else objective.worst(theta)
        out.append((name if theta is not None else f"{name} ({why})", theta, cost))
    out.sort(key=lambda s: s[2])
    return out


def _no_start(starts, decay) -> SolverError:
    what = "; ".join(f"{name}: {'not stabilising' if theta is not None else 'failed'}"
                     for name, theta, _ in starts)
    need = f"mean-square abscissa <= {-decay:g}" if decay is not None else "mean-square stable"
    # not a proof that no stabilising gain of this structure exists: a local method failed
    return SolverError(f"tune: no start gives a {need} loop with this structure ({what});"
                       " pass initial= with stabilising gains", solver="tune",
                       status="no stabilising start")


def _restart_points(theta0: np.ndarray, objective: _Objective, restarts: int,
                    rng: np.random.Generator) -> list[np.ndarray]:
    scale = RESTART_SCALE * (np.abs(theta0) + np.abs(theta0).mean() + 1e-3)
    points = []
    for _ in range(restarts):
        for shrink in (1.0, 0.5, 0.25, 0.125):
            theta = theta0 + shrink * scale * rng.standard_normal(theta0.shape)
            if math.isfinite(objective.worst(theta)):
                points.append(theta)
                break
    return points


def _search_value(problem: TuneProblem, K: np.ndarray, decay: float | None,
                  guess: float) -> float:
    """Worst certified upper value of the H-infinity norm over the loops (inf: unstable)."""
    h2 = [c.evaluate(K, False, decay).cost for c in problem.costs]
    if not all(math.isfinite(c) for c in h2):
        return math.inf
    guess = guess if math.isfinite(guess) else math.sqrt(max(h2)) + 1e-12
    return max(upper_value(*c.hinf_loop(K), guess, SEARCH_RTOL) for c in problem.costs)


def _guarded(evaluate):
    """``evaluate`` with a numerical failure at a point counted as ``inf`` at that point."""
    def value(*args) -> float:
        try:
            return evaluate(*args)
        except NUMERICAL_FAILURES:
            return math.inf
    return value


def _polish_hinf(problem: TuneProblem, structure: GainStructure, theta0: np.ndarray,
                 decay: float | None, evaluations: int):
    """Nelder-Mead on the certified upper values, from theta0 (module docstring).

    Returns the points to certify, the best first, the history and the iterations.
    """
    seen: dict[bytes, float] = {}
    search = _guarded(_search_value)

    def value(theta: np.ndarray) -> float:
        key = theta.tobytes()
        if key not in seen:
            finite = [v for v in seen.values() if math.isfinite(v)]
            guess = min(finite) if finite else math.inf
            seen[key] = search(problem, structure.gains(theta), decay, guess)
        return seen[key]

    start = value(theta0)
    history = [start]
    with np.errstate(all="ignore"):
        res = scipy.optimize.minimize(value, theta0, method="Nelder-Mead",
                                      callback=lambda xk: history.append(value(xk)),
                                      options={"maxfev": evaluations, "xatol": 1e-6,
                                               "fatol": 1e-6 * start
                                               if math.isfinite(start) else 0.0})
    points = [res.x, theta0] if res.fun < start else [theta0]
    return points, np.array(history), int(res.nit)


def _hinf(cost, K):
    loop, F = cost.hinf_loop(K)
    return hinf_norm(loop, feedthrough=F)


class _CertificationFailed(Exception):
    """mjls.hinf_norm failed numerically on the loop of a candidate (its cause)."""


def _certified(problem, structure, points, decay):
    """The first of ``points`` that ``_verify`` certifies, with its facts."""
    failures = []
    for theta in points:
        try:
            return theta, _verify(problem, structure, theta, "hinf", decay)
        except _CertificationFailed as err:
            failures.append(str(err.__cause__).split("\n")[0])
    raise SolverError("tune: mjls.hinf_norm failed on every candidate of the H-infinity "
                      f"polish ({'; '.join(failures)})", solver="tune",
                      status="certification failed")


def _verify(problem: TuneProblem, structure: GainStructure, theta: np.ndarray,
            criterion: str, decay: float | None):
    """Exact analysis of every loop: (norms, worst index, closed loop, abscissa, cert)."""
    K = structure.gains(theta)
    norms, loops, abscissae, certs = [], [], [], []
    for cost in problem.costs:
        loop = cost.loop(K)
        verdict = ms_stability(loop)
        limit = 0.0 if decay is None else -decay
        if not (verdict.stable and verdict.abscissa <= limit):
            raise SolverError(f"tune: the tuned gains fail the exact test (mean-square "
                              f"abscissa {verdict.abscissa:.4g}, required <= {limit:g})",
                              solver="tune", status="verification failed")
        if criterion == "hinf":
            try:
                cert = _hinf(cost, K)
            except NUMERICAL_FAILURES as err:
                raise _CertificationFailed from err
            norms.append(float(cert.norm))
            certs.append(cert)
        else:
            norms.append(math.sqrt(h2_norm(loop) ** 2 + cost.held_noise(K)))
            certs.append(None)
        loops.append(loop)
        abscissae.append(verdict.abscissa)
    worst = int(np.argmax(norms))
    return tuple(norms), loops[worst], abscissae[worst], certs[worst]


def tune(
    sys: MarkovJumpSystem,
    *,
    criterion: str = "h2",
    feedback: str = "output",
    detector: Any = None,
    structure: GainStructure | None = None,
    output: Any = None,
    control_weight: Any = None,
    input: Any = None,
    sample_period: float | None = None,
    measurement: str = "white",
    generators: Any = None,
    decay: float | None = None,
    initial: Any = None,
    restarts: int = RESTARTS,
    rng: Any = None,
    maxiter: int = MAXITER,
    hinf_evaluations: int = HINF_EVALUATIONS,
) -> TuneResult:
    r"""Structured static gains optimised on the exact closed-loop H2 or H-infinity criterion.

    The loop :math:`u = K_{g(i)} (C_i x + D_i v)` (output feedback; state feedback
    :math:`u = K_{g(i)} x`) with the gains of ``structure`` is judged on the performance
    output :math:`z = [C_{z,i} x;\ D_{u,i} u]`, driven by the noise ``input`` and the
    measurement noise through the gain.  The exact stationary cost and its gradient
    (``mjls.tuning.cost``) are minimised over the structure's parameters from stabilising
    starts (module docstring), and the best result is verified by the exact analysis
    (:func:`mjls.ms_stability`, :func:`mjls.h2_norm`, :func:`mjls.hinf_norm`).

    Parameters
    ----------
    sys : MarkovJumpSystem
        The open loop, continuous or discrete time.
    criterion : {'h2', 'hinf'}
        The exact stationary H2 cost, or the certified H-infinity norm from the noise and
        disturbance inputs (``input`` and the measurement noise) to ``z``.
    feedback : {'output', 'state'}
        ``u = K y`` (measurements ``C_i``, noise ``D_i`` of ``sys``) or ``u = K x``.
    detector : Detector, optional
        Gains indexed by the detector's output: the loop is the one on the joint chain of
        :func:`mjls.detector_feedback`.
    structure : GainStructure, optional
        The free entries; default one gain per mode (per detector output with a detector).
        It must give (m, p) gains (p = n for state feedback) for every mode of the loop's
        chain (the joint chain with a detector).
    output : {None, 'state'} or array_like, optional
        :math:`C_{z,i}` (r, n); default the identity.
    control_weight : array_like, optional
        :math:`D_{u,i}` (k, m); default the identity.
    input : {None, 'process_noise', 'disturbance', 'input'} or array_like, optional
        Where the white noise (H2) or disturbance (H-infinity) enters besides the
        measurement noise; default ``sys``'s process noise.
    sample_period : float, optional
        Tune and verify the sampled-data loop at this period (zero-order hold, exact
        discretisation of :func:`mjls.discretize`; continuous-time ``sys`` only).  The
        cost is then the stationary one at the sampling instants, with the noise that the
        held input carries.
    measurement : {'white', 'sampled'}
        The per-sample measurement noise of the sampled loop, as in :func:`mjls.discretize`.
    generators : sequence of array_like, optional
        Generators (e.g. ``GeneratorBox.vertices()``) over which the worst criterion is
        minimised; default ``sys.generator`` alone.
    decay : float, optional
        Require the mean-square abscissa to be at most ``-decay`` (module docstring).
    initial : array_like, optional
        Start gains, one per gain index of the structure (or one for all); default: the
        existing designs of the module docstring.
    restarts : int
        Seeded random restarts around the best start (default ``RESTARTS`` = 2).
    rng : int or numpy.random.Generator, optional
        Seed or generator of the restarts.
    maxiter : int
        Iterations of each BFGS run (default ``MAXITER`` = 400).
    hinf_evaluations : int
        Trial points of the H-infinity polish (default 60), each ranked by a certified
        upper value of its norm; :func:`mjls.hinf_norm` certifies the end point.

    Returns
    -------
    TuneResult
        ``.gains`` (one per gain index), ``.closed_loop``, ``.norm`` by exact analysis,
        ``.history`` and ``.plot_history()``.

    Raises
    ------
    ValueError
        On bad arguments.
    mjls.SolverError
        If no start is stabilising (the message names every start tried), if the result
        fails the exact test, or (``'hinf'``) if :func:`mjls.hinf_norm` fails on the end
        point and on the H2 design alike: the local search failed, which proves nothing
        about the structure.

    Examples
    --------
    Output feedback of a double integrator that measures only the position while the
    mode chain is in mode 0, and both states in mode 1:

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(
    ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([1.0, 0]), np.eye(2)],
    ...     [[-1, 1], [2, -2]], noise=0.1 * np.eye(2), process_noise=[[0], [1]])
    >>> res = mjls.tune(sys, rng=0)
    >>> res.verified, res.norm <= min(c for _, c in res.starts)
    (True, True)
    """
    sys = check_system(sys, "sys")
    criterion = check_option(criterion, "criterion", ("h2", "hinf"))
    feedback = check_option(feedback, "feedback", ("state", "output"))
    if decay is not None:
        decay = check_positive(decay, "decay")
    restarts = check_int(restarts, "restarts", minimum=0)
    maxiter = check_int(maxiter, "maxiter")
    hinf_evaluations = check_int(hinf_evaluations, "hinf_evaluations")
    problem = TuneProblem(sys, feedback, detector, output, control_weight, input,
                          sample_period, check_measurement(measurement), generators)
    structure = problem.structure(structure)
    objective = _Objective(problem, structure, decay)
    starts = _starts(problem, structure, objective, initial)
    good = [(name, theta) for name, theta, cost in starts if math.isfinite(cost)]
    if not good:
        raise _no_start(starts, decay)
    name, theta0 = good[0]
    points = [theta0, *_restart_points(theta0, objective, restarts, np.random.default_rng(rng))]
    runs = [_run_bfgs(objective, theta, maxiter) for theta in points]
    theta, history, iterations = min(runs, key=lambda r: objective.worst(r[0]))
    if criterion == "hinf":
        points, history, iterations = _polish_hinf(problem, structure, theta, decay,
                                                   hinf_evaluations)
        theta, (norms, loop, abscissa, cert) = _certified(problem, structure, points, decay)
    else:
        norms, loop, abscissa, cert = _verify(problem, structure, theta, criterion, decay)
    outputs = None if detector is None else tuple(detector.output_names)
    return TuneResult(
        gains=tuple(structure.stack(theta)), closed_loop=loop,
        criterion="Hinf" if criterion == "hinf" else "H2", feedback=feedback,
        norm=max(norms), abscissa=abscissa, certificate=cert, outputs=outputs,
        structure=structure, theta=theta, history=history, start=name,
        starts=tuple((n, math.sqrt(c)) for n, _, c in starts),
        norms=norms, sample_period=problem.sample_period, decay=decay, iterations=iterations)
