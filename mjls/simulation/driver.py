"""The public entry point: argument checks, the plan, chunks, executors and the merge."""

from __future__ import annotations

import math
from collections.abc import Callable, Generator, Mapping
from concurrent.futures import Executor, Future
from typing import Any

import numpy as np

from .._validation import (
    as_vector,
    check_distribution,
    check_flag,
    check_int,
    check_measurement,
    check_positive,
    check_timepts,
    disturbance_function,
)
from ..model import MarkovJumpSystem, check_system
from .controller import Controller, StaticGain
from .engine import NonFiniteInputs, Plan, run_chunk, side_by_side
from .flow import Flow
from .result import SimulationResult
from .streams import PATHS_PER_STREAM

#: Default number of paths per chunk (bounds the working memory of one chunk).
DEFAULT_CHUNK_PATHS = 10_000

#: With an executor and no ``chunk_size``, the paths are split into about this many chunks.
EXECUTOR_CHUNKS = 16

#: Relative tolerance for the spacing of ``timepts`` against a controller's sample period.
SPACING_RTOL = 1e-9

#: Default bound on the expected number of jumps of the chain over all paths (continuous
#: time): ``n_paths * max_i q_i * (t_end - t_0)``.  Beyond it :func:`simulate` refuses to
#: start (each jump costs work and memory); raise it with ``max_jumps``.
MAX_JUMPS = 5e7

#: Step lengths that agree to this relative tolerance share their exact operators (the
#: difference is below the rounding error of the operators themselves).
STEP_RTOL = 1e-12


def simulate(
    sys: MarkovJumpSystem,
    timepts: Any,
    initial_state: Any,
    initial_mode: Any,
    *,
    n_paths: int = 1,
    rng: Any = None,
    disturbance: Callable[[float], Any] | Any = None,
    controller: Controller | None = None,
    measurement: str = "white",
    events: Mapping[str, Callable[[float, np.ndarray], Any]] | None = None,
    executor: Executor | None = None,
    chunk_size: int | None = None,
    return_paths: bool = True,
    max_jumps: float = MAX_JUMPS,
) -> SimulationResult:
    r"""Monte Carlo sample paths of a Markov jump linear system.

    Without a controller ``sys`` is simulated with ``u = 0`` (pass a closed loop from
    :meth:`MarkovJumpSystem.feedback`): the chain by exponential holding times and the
    linear SDE between jumps by matrix exponentials and exact noise covariances (module
    docstring), so the statistics at ``timepts`` have no discretisation bias.  With a
    ``controller`` the open-loop ``sys`` runs under sampled-data control: at each
    ``t_k`` the controller gets the corrupted measurements and mode flags of all paths and
    its output is held until ``t_{k+1}``; the flow over each interval, jumps of the chain
    inside it included, is again exact.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Continuous- or discrete-time system.
    timepts : array_like, shape (T,)
        Increasing sample times; the initial condition holds at ``timepts[0]``.  With a
        controller they must be uniformly spaced by ``controller.sample_period``.  In
        discrete time, non-negative multiples of ``dt`` (every step in between is
        simulated; consecutive steps are required with a controller or a sampled
        disturbance).
    initial_state : array_like, shape (n,)
        Initial state, the same for every path.
    initial_mode : int or array_like or None
        Initial mode, or a distribution over the modes from which each path draws its own;
        None means the stationary distribution.
    n_paths : int, optional
        Number of sample paths (default 1).
    rng : int, numpy.random.SeedSequence, numpy.random.Generator or None, optional
        Seed.  The same seed gives the same paths; a Generator contributes entropy (and
        advances), None takes fresh entropy from the operating system.
    disturbance : callable or array_like, optional
        Known input ``d(t)``: a function of time returning shape (l,), or an array (l, T)
        sampled on ``timepts``.  It is held constant over each interval at its value at
        ``t_k`` (zero-order hold), which matches :func:`mjls.moment_response` exactly for
        the sampled array.
    controller : Controller, optional
        Controller closing the loop around the open-loop ``sys``; see :class:`Controller`
        and :class:`StaticGain`.
    measurement : {'white', 'sampled'}, optional
        Measurement model seen by the controller in continuous time: ``'white'`` (default)
        ``y_k = C_i x + D_i xi / sqrt(h)``, the white-noise measurement averaged over one
        period; ``'sampled'`` ``y_k = C_i x + D_i xi``.  In discrete time both mean
        ``y_k = C_i x_k + D_i w_k``.
    events : dict of str to callable, optional
        Predicates ``f(t, x) -> bool array (n_paths_in_chunk,)`` with ``x`` of shape
        (n_paths_in_chunk, n); the result records the first grid time at which each holds.
    executor : concurrent.futures.Executor, optional
        Runs the chunks, e.g. a ``ProcessPoolExecutor`` or ``client.get_executor()`` of a
        ``dask.distributed`` client.  The results are identical to a serial run.
    chunk_size : int, optional
        Paths per chunk: a multiple of :data:`PATHS_PER_STREAM`, or at least ``n_paths``.
        Default :data:`DEFAULT_CHUNK_PATHS`, or about :data:`EXECUTOR_CHUNKS` chunks with an
        executor.  The results do not depend on it.
    return_paths : bool, optional
        If False keep only the running mean and covariance of the state, the mode shares
        and the events (memory independent of ``n_paths``).
    max_jumps : float, optional
        Refuse to start a continuous-time simulation whose expected number of jumps of the
        chain, bounded by ``n_paths * max_i q_i * (timepts[-1] - timepts[0])``, exceeds
        this (default :data:`MAX_JUMPS`, 5e7: minutes of work and gigabytes of jump
        records).  Fast switching is better studied with :func:`mjls.moment_response`.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ValueError
        On arguments of the wrong type, shape or value, naming the argument, and if a
        controller returns inputs of the wrong shape or non-finite values (for a
        :class:`StaticGain` whose loop sampled at its period is not mean-square stable,
        the message says so and gives the exact spectral radius), or an event predicate
        returns the wrong shape; if the expected number of jumps exceeds ``max_jumps``
        (the message gives the number).

    Examples
    --------
    The ACC loop of the source paper with its PGC gains: the Monte Carlo mean of the
    distance error after 2 s against the exact mean.

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem(
    ...     [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)], [[-4, 4], [0.5, -0.5]],
    ...     noise=[np.eye(2), np.diag([0.05, 0.5])])
    >>> cl = sys.feedback([[[0, -2.52]], [[-2.61, -1.76]]])
    >>> t = np.linspace(0, 2, 21)
    >>> res = mjls.simulate(cl, t, [-5, -4], 1, n_paths=400, rng=1)
    >>> exact = mjls.moment_response(cl, t, [-5, -4], 1)
    >>> res.states.shape, res.modes.shape
    ((400, 2, 21), (400, 21))
    >>> se = res.std[0, -1] / np.sqrt(400)
    >>> bool(abs(res.mean[0, -1] - exact.mean[0, -1]) < 4 * se)
    True

    The same loop under a sampled-data static-gain controller with period 0.01 s:

    >>> ctrl = mjls.StaticGain([[[0, -2.52]], [[-2.61, -1.76]]], sample_period=0.01)
    >>> res = mjls.simulate(sys, np.arange(201) * 0.01, [-5, -4], 1, n_paths=50, rng=1,
    ...                     controller=ctrl)
    >>> res.inputs.shape
    (50, 1, 201)
    """
    sys = check_system(sys, "sys")
    t = check_timepts(_not_boolean(timepts, "timepts"))
    n_paths = check_int(n_paths, "n_paths")
    root = _root_seed(rng)
    check_measurement(measurement)
    check_flag(return_paths, "return_paths")
    events = _check_events(events)
    if executor is not None and not callable(getattr(executor, "submit", None)):
        raise ValueError(
            "executor must be a concurrent.futures.Executor (an object with a submit "
            f"method), got {type(executor).__name__}"
        )
    limit = check_positive(max_jumps, "max_jumps")
    if not sys.isdtime():
        _check_jump_budget(sys, t, n_paths, limit)
    plan = _plan(sys, t, initial_state, initial_mode, disturbance, controller, measurement,
                 events, bool(return_paths))
    chunks = _chunks(n_paths, chunk_size, executor is not None)
    try:
        if executor is None:   # chunk by chunk: merged as they come (bounded memory)
            return _merge((run_chunk(plan, root, blocks, c) for c, blocks in enumerate(chunks)),
                          plan, n_paths, sys)
        outs = _run_on(executor, plan, root, chunks)
        try:
            return _merge(outs, plan, n_paths, sys)
        finally:
            outs.close()       # on any error: cancel the chunks not yet started
    except NonFiniteInputs as err:
        raise NonFiniteInputs(_diverged(sys, controller, measurement) or str(err)) from err


def _diverged(sys: MarkovJumpSystem, controller: Any, measurement: str) -> str | None:
    """Why a static-gain loop ran to infinite inputs: its sampled loop, if MS unstable.

    The exact test (:func:`mjls.ms_stability`) of the loop sampled at the controller's
    period with the mode held over each period (:func:`mjls.discretize`) costs far less
    than the simulation, so the message can state the cause instead of the symptom.
    """
    from ..estimation import discretize
    from ..moments import ms_stability

    if not isinstance(controller, StaticGain):
        return None
    h = controller.sample_period
    plant = discretize(sys, h, measurement=measurement) if sys.isctime() else sys
    gains = np.broadcast_to(controller.gains, (sys.nmodes, *controller.gains.shape[1:]))
    verdict = ms_stability(plant.feedback(gains))
    if verdict.stable:
        return None
    return (f"the controller returned NaN or infinite inputs: the loop of these gains sampled "
            f"at sample_period {h:g} (zero-order hold) is not mean-square stable, exact "
            f"spectral radius of its second-moment operator {verdict.radius:.6g} >= 1 "
            "(mjls.check_sampled tests a design at its period)")


def _plan(sys: MarkovJumpSystem, t: np.ndarray, initial_state: Any, initial_mode: Any,
          disturbance: Any, controller: Any, measurement: str, events: dict,
          return_paths: bool) -> Plan:
    """Validate the rest of the arguments and gather what every chunk needs."""
    N, n, l = sys.nmodes, sys.nstates, sys.ndisturbances
    x0 = as_vector(_not_boolean(initial_state, "initial_state"), "initial_state", n)
    pi0 = (sys.stationary_distribution() if initial_mode is None
           else check_distribution(initial_mode, N, "initial_mode"))
    discrete = sys.isdtime()
    dt = (1.0 if sys.dt is True else float(sys.dt)) if discrete else 0.0
    steps = _discrete_steps(t, dt) if discrete else None
    consecutive = steps is None or bool(np.all(np.diff(steps) == 1))
    if controller is not None:
        _check_controller(controller, sys, t, dt, consecutive)
    dist = _disturbance_grid(disturbance, t, l, steps, dt, consecutive)
    arrays = sys.stacked
    m = 0 if controller is None else sys.ninputs
    B = arrays.B if m else np.zeros((N, n, 0))
    meas_scale = 1.0
    if controller is None:
        meas_scale = 0.0
    elif measurement == "white" and not discrete:
        meas_scale = 1.0 / math.sqrt(controller.sample_period)
    flow = None
    if discrete:
        G = arrays.process_noise
        g = G.shape[2] if np.any(G) else 0
        ops = [side_by_side(np.concatenate([arrays.A, B, arrays.disturbance, G[:, :, :g]], 2))]
        op_of_step = np.zeros(dist.shape[1], dtype=np.int64)
        nz = g
    else:
        G = arrays.process_noise
        flow = Flow(arrays.A, np.concatenate([B, arrays.disturbance], 2),
                    G @ np.swapaxes(G, 1, 2), m, float(np.max(np.diff(t))) if t.size > 1 else 0.0)
        ops, op_of_step = _step_ops(flow, t)
        nz = n if flow.noisy else 0
    return Plan(
        discrete=discrete, dt=dt, time=t, steps=steps, dims=(N, n, m, l, nz),
        C=np.asarray(arrays.C), D=np.asarray(arrays.noise), generator=np.asarray(sys.generator),
        x0=x0, pi0=pi0, dist=dist, controller=controller, meas_scale=meas_scale, flow=flow,
        ops=ops, op_of_step=op_of_step, events=events, return_paths=return_paths,
    )


def _step_ops(flow: Flow, t: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """Operators of the distinct step lengths of the grid (equal to ``STEP_RTOL``)."""
    h = np.diff(t)
    order = np.argsort(h, kind="stable")
    hs = h[order]
    new = np.ones(hs.size, dtype=bool)
    new[1:] = hs[1:] > hs[:-1] * (1 + STEP_RTOL)
    op_of_step = np.empty(h.size, dtype=np.int64)
    op_of_step[order] = np.cumsum(new) - 1
    ops = []
    for length in hs[new]:
        phi, gam, L = flow.step(float(length))
        parts = [phi, gam] if L is None else [phi, gam, L]
        ops.append(side_by_side(np.concatenate(parts, 2)))
    return ops, op_of_step


def _check_jump_budget(sys: MarkovJumpSystem, t: np.ndarray, n_paths: int,
                       limit: float) -> None:
    rate = float(np.max(-np.diag(sys.generator)))
    span = float(t[-1] - t[0]) if t.size else 0.0
    expected = n_paths * rate * span
    if expected > limit:
        raise ValueError(
            f"the simulation would take up to {expected:.3g} jumps of the chain "
            f"(n_paths {n_paths} x fastest leaving rate {rate:.3g} x horizon {span:.3g}), "
            f"more than max_jumps = {limit:.3g}; use fewer paths, a shorter horizon, "
            "mjls.moment_response, or raise max_jumps"
        )


def _run_on(executor: Executor, plan: Plan, root: np.random.SeedSequence,
            chunks: list[list[tuple[int, int]]]) -> Generator[Any, None, None]:
    """The chunks' outputs in order from ``executor``.

    On any error or interrupt (also one raised while the outputs are merged, which closes
    this generator) the chunks not yet started are cancelled.  Running chunks cannot be
    stopped from here; the executor, which the caller owns, is left open.
    """
    futures: list[Future] = []
    try:
        for c, blocks in enumerate(chunks):
            futures.append(executor.submit(run_chunk, plan, root, blocks, c))
        for f in futures:
            yield f.result()
    except BaseException:
        for f in futures:
            f.cancel()
        raise


# -- argument checks -------------------------------------------------------------------------
def _not_boolean(value: Any, name: str) -> Any:
    """Refuse booleans where numbers are meant (numpy would read True as 1.0)."""
    if isinstance(value, np.ndarray):
        bad = value.dtype == bool
    elif isinstance(value, (list, tuple)):
        try:
            flat = np.asarray(value, dtype=object).flat
        except ValueError:            # ragged: the number check that follows says so
            flat = []
        bad = any(isinstance(v, (bool, np.bool_)) for v in flat)
    else:
        bad = isinstance(value, (bool, np.bool_))
    if bad:
        raise ValueError(f"{name} must hold numbers, got booleans: {value!r}")
    return value


def _root_seed(rng: Any) -> np.random.SeedSequence:
    if isinstance(rng, np.random.SeedSequence):
        return rng
    if isinstance(rng, np.random.Generator):
        return np.random.SeedSequence(rng.integers(0, 2**63, size=4).tolist())
    if rng is None:
        return np.random.SeedSequence()
    if isinstance(rng, (bool, np.bool_)):
        raise ValueError(f"rng must be a seed, a SeedSequence or a Generator, got {rng!r}")
    try:
        return np.random.SeedSequence(rng)
    except (TypeError, ValueError):
        raise ValueError(
            "rng must be None, a non-negative integer (or sequence of them), a "
            f"numpy.random.SeedSequence or a numpy.random.Generator, got {rng!r}"
        ) from None


def _check_events(events: Any) -> dict[str, Callable]:
    if events is None:
        return {}
    if not isinstance(events, Mapping):
        raise ValueError(
            f"events must be a dict of name -> predicate, got {type(events).__name__}"
        )
    for name, pred in events.items():
        if not isinstance(name, str) or not callable(pred):
            raise ValueError(
                f"events must map names (str) to callables f(t, x), got {name!r}: {pred!r}"
            )
    return dict(events)


def _discrete_steps(t: np.ndarray, dt: float) -> np.ndarray:
    steps = t / dt
    k = np.rint(steps).astype(np.int64)
    if not np.allclose(steps, k, rtol=0, atol=1e-9) or np.any(k < 0):
        raise ValueError(
            f"timepts must be non-negative multiples of dt = {dt:g} for a discrete-time system"
        )
    return k


def _check_controller(controller: Any, sys: MarkovJumpSystem, t: np.ndarray, dt: float,
                      consecutive: bool) -> None:
    if not isinstance(controller, Controller):
        raise ValueError(
            f"controller must be an instance of mjls.Controller, got {type(controller).__name__}"
        )
    h = check_positive(getattr(controller, "sample_period", None), "controller.sample_period")
    if dt:
        if abs(h - dt) > SPACING_RTOL * dt:
            raise ValueError(
                f"controller.sample_period ({h:g}) must equal the system's dt ({dt:g}) in "
                "discrete time"
            )
        if not consecutive:
            raise ValueError("timepts must be consecutive steps when a controller is used")
    elif t.size > 1 and not np.allclose(np.diff(t), h, rtol=SPACING_RTOL, atol=0):
        raise ValueError(
            "timepts must be uniformly spaced by controller.sample_period "
            f"({h:g}) when a controller is used, got spacings from {np.diff(t).min():g} "
            f"to {np.diff(t).max():g}"
        )
    controller.check_system(sys)


def _disturbance_grid(disturbance: Any, t: np.ndarray, l: int, steps: np.ndarray | None,
                      dt: float, consecutive: bool) -> np.ndarray:
    """The known input at every sample time (continuous) or every step (discrete)."""
    if disturbance is not None and l == 0:
        raise ValueError("disturbance was given but sys has no disturbance inputs (l = 0)")
    dist = disturbance_function(disturbance, t, l)
    if steps is None:
        if dist is None:
            return np.zeros((l, t.size))
        if callable(dist):
            return np.stack([dist(s) for s in t], axis=1) if t.size else np.zeros((l, 0))
        return dist
    all_steps = np.arange(steps[0], steps[-1] + 1)
    if dist is None:
        return np.zeros((l, all_steps.size))
    if callable(dist):
        return np.stack([dist(k * dt) for k in all_steps], axis=1)
    if not consecutive:
        raise ValueError(
            "a sampled disturbance needs timepts at every step (consecutive samples) "
            "in discrete time"
        )
    return dist


def _chunks(n_paths: int, chunk_size: Any, with_executor: bool) -> list[list[tuple[int, int]]]:
    """Chunks as lists of (block index, block size)."""
    n_blocks = -(-n_paths // PATHS_PER_STREAM)
    if chunk_size is None:
        per = -(-DEFAULT_CHUNK_PATHS // PATHS_PER_STREAM)
        if with_executor:
            per = min(per, max(1, -(-n_blocks // EXECUTOR_CHUNKS)))
    else:
        chunk_size = check_int(chunk_size, "chunk_size")
        if chunk_size >= n_paths:
            per = n_blocks
        elif chunk_size % PATHS_PER_STREAM:
            raise ValueError(
                f"chunk_size must be a multiple of PATHS_PER_STREAM = {PATHS_PER_STREAM} "
                f"(paths share random streams in blocks of that size) or at least n_paths "
                f"= {n_paths}, got {chunk_size}"
            )
        else:
            per = chunk_size // PATHS_PER_STREAM
    sizes = [min(PATHS_PER_STREAM, n_paths - b * PATHS_PER_STREAM) for b in range(n_blocks)]
    return [list(zip(range(s, min(s + per, n_blocks)), sizes[s:s + per], strict=True))
            for s in range(0, n_blocks, per)]


# -- merging chunks ----------------------------------------------------------------------------
def _merge(outs, plan: Plan, n_paths: int, sys: MarkovJumpSystem) -> SimulationResult:
    N, n = plan.dims[:2]
    T = plan.time.size
    keys = ("states", "outputs", "inputs", "modes")
    paths: dict[str, list[np.ndarray]] = {key: [] for key in keys}
    events: dict[str, list[np.ndarray]] = {name: [] for name in plan.events}
    counts = np.zeros((N, T), dtype=np.int64)
    total = 0
    mean = np.zeros((n, T))
    m2 = np.zeros((n, n, T))
    for out in outs:
        for name in events:
            events[name].append(out.events[name])
        if plan.return_paths:
            for key in keys:
                paths[key].append(getattr(out, key))
            continue
        counts += out.mode_counts
        # Chan, Golub and LeVeque's pairwise update, block by block in block order.
        for size, mb, m2b in zip(out.block_sizes, out.block_mean, out.block_m2, strict=True):
            new = total + size
            delta = mb - mean
            mean = mean + delta * (size / new)
            m2 = m2 + m2b + np.einsum("it,jt->ijt", delta, delta) * (total * size / new)
            total = new
    arrays = {}
    if plan.return_paths:
        # Chunks store time-major (T, c, ...) arrays; the result exposes (n_paths, ..., T)
        # views of them.
        for key in keys:
            parts = paths[key]
            arrays[key] = (None if parts[0] is None else
                           parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1))
        counts = None
        if arrays["inputs"] is None:
            arrays["inputs"] = np.empty((T, n_paths, 0))
        arrays = {key: None if arr is None else arr.T if arr.ndim == 2 else arr.transpose(1, 2, 0)
                  for key, arr in arrays.items()}
    dist = plan.dist[:, plan.steps - plan.steps[0]] if plan.discrete else plan.dist
    return SimulationResult(
        time=plan.time, states=arrays.get("states"), outputs=arrays.get("outputs"),
        inputs=arrays.get("inputs"), modes=arrays.get("modes"),
        events={name: np.concatenate(v) for name, v in events.items()},
        disturbance=dist,
        n_paths=n_paths, mean=None if plan.return_paths else mean,
        m2=None if plan.return_paths else 0.5 * (m2 + np.swapaxes(m2, 0, 1)),
        mode_counts=counts, state_labels=sys.state_labels,
        output_labels=sys.output_labels,
        input_labels=sys.input_labels if plan.controller is not None else (),
        mode_names=sys.mode_names, sysname=sys.name, output_matrices=plan.C,
    )
