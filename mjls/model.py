r"""The Markov jump linear system model.

A Markov jump linear system (MJLS) with N modes has one linear model per mode and a
Markov chain :math:`r(t) \in \{0, \dots, N-1\}` that selects the active one.  In
continuous time (``dt = 0``, the source paper's setting)

.. math::

    dx &= (A_i x + B_i u + E_i d(t))\,dt + G_i\,dw_x, \\
    y\,dt &= C_i x\,dt + D_i\,dw_y, \qquad i = r(t),

with a generator :math:`Q` (``q_ij`` is the rate of jumping from mode ``i`` to mode ``j``,
rows sum to zero) and independent Wiener processes :math:`w_x, w_y`.  :math:`D_i` is the
measurement-noise gain (the paper's ``D(i)``), called ``noise`` here because in
python-control ``D`` is a feedthrough matrix.  In discrete time (``dt > 0``)

.. math::

    x_{k+1} = A_i x_k + B_i u_k + E_i d_k + G_i w_{x,k}, \qquad
    y_k = C_i x_k + D_i w_{y,k},

with standard normal :math:`w_k` and a transition probability matrix
:math:`P_{ij} = \Pr(r_{k+1} = j \mid r_k = i)` in place of the generator.

Modes are numbered from 0.  Per-mode matrices are stored stacked, shape (N, r, c).

The module is over 700 lines because the class keeps together what a user meets first:
construction (from arrays or from python-control mode models), the python-control view
:meth:`MarkovJumpSystem.mode`, feedback, and the text, HTML and LaTeX views.
"""

from __future__ import annotations

import sys as pysys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from . import _markov
from ._validation import as_mode_stack, check_flag, check_generator, check_labels, check_mode

if TYPE_CHECKING:
    import control

__all__ = ["MarkovJumpSystem", "ModeArrays"]

ArrayLike = Any

#: Largest number of matrix entries (generator included) that ``repr`` and the notebook
#: view print; a larger system is summarised by the shapes (``describe(full=True)``).
DISPLAY_ENTRIES = 250
#: A summarised system still shows its generator when it has at most this many modes.
SUMMARY_MODES = 8


class ModeArrays(NamedTuple):
    """The per-mode matrices of a :class:`MarkovJumpSystem`, stacked along the first axis.

    Every field is a read-only array of shape (N, rows, cols): ``A`` (N, n, n), ``B``
    (N, n, m), ``C`` (N, p, n), ``noise`` (N, p, q), ``process_noise`` (N, n, g) and
    ``disturbance`` (N, n, l).  Absent gains have zero columns.

    Examples
    --------
    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(-1, 1, 1, [[-1, 1], [1, -1]])
    >>> sys.stacked.A.shape, sys.stacked.noise.shape
    ((2, 1, 1), (2, 1, 0))
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    noise: np.ndarray
    process_noise: np.ndarray
    disturbance: np.ndarray


def _is_discrete(dt: Any) -> bool:
    if dt is True:
        return True
    if dt is None or dt is False or isinstance(dt, (str, bytes, complex, np.complexfloating)):
        raise ValueError(
            f"dt must be 0 (continuous time), a positive sample period or True, got {dt!r}"
        )
    try:
        value = float(dt)
    except (TypeError, ValueError):
        raise ValueError(f"dt must be 0 or a positive number, got {dt!r}") from None
    if not np.isfinite(value) or value < 0:
        raise ValueError(f"dt must be 0 or a positive number, got {dt!r}")
    return value > 0


class _ModelsDefault:
    """The default ``dt``: 0, or the time base of python-control mode models."""

    def __repr__(self) -> str:
        return "0"


_MODELS_DT: Any = _ModelsDefault()


def _control_models(value: Any) -> Any:
    """``value``'s python-control systems as StateSpace (one, or a list); None if it has none."""
    control = pysys.modules.get("control")  # a python-control object implies it is imported
    if control is None:
        return None
    items = list(value) if isinstance(value, (list, tuple)) else [value]
    lti = [isinstance(item, control.LTI) for item in items]
    if not any(lti):
        return None
    if not all(lti):
        raise ValueError("A must hold either matrices or python-control systems, not both")
    out = []
    for i, item in enumerate(items):
        try:
            out.append(item if isinstance(item, control.StateSpace) else control.ss(item))
        except (ValueError, TypeError) as exc:
            raise ValueError(f"A[{i}] cannot be converted by control.ss: {exc}") from None
    return out if isinstance(value, (list, tuple)) else out[0]


def _unpack_models(models: Any, B: Any, C: Any, dt: Any, given: tuple) -> tuple:
    """A, B, C stacks, the common ``dt`` and the signal names of python-control models.

    ``models`` is one StateSpace (shared by every mode) or a list of them; ``given`` holds
    the state, input and output names passed explicitly (or None each); the others come
    from the models, which must agree on them.
    """
    shared = not isinstance(models, list)
    models = [models] if shared else models
    from control.iosys import common_timebase

    if B is not None or C is not None:
        hint = (": pass the generator by keyword, MarkovJumpSystem(models, generator=Q)"
                if C is None else " (they are the models' B and C)")
        raise ValueError(f"B and C must not be given when A holds python-control mode "
                         f"models{hint}")
    where = ["A"] if shared else [f"A[{i}]" for i in range(len(models))]
    common, source = (None, None) if dt is _MODELS_DT else (dt, f"dt = {dt!r}")
    for label, model in zip(where, models, strict=True):
        sizes = (model.nstates, model.ninputs, model.noutputs)
        first = (models[0].nstates, models[0].ninputs, models[0].noutputs)
        if sizes != first:
            raise ValueError(f"{label} has (states, inputs, outputs) = {sizes}, {where[0]} "
                             f"has {first}: every mode must have the same sizes")
        if np.any(model.D != 0):
            raise ValueError(f"{label} has a nonzero feedthrough D; a MarkovJumpSystem has "
                             "none (y = C_i x + D_i w, where D_i is the noise gain)")
        try:
            common = common_timebase(common, model.dt)
        except ValueError:
            raise ValueError(f"{label} has dt = {model.dt!r}, incompatible with {source}"
                             ) from None
        if source is None and model.dt is not None:
            source = f"{label}'s dt = {model.dt!r}"
    names = []
    for attr, explicit in zip(("state_labels", "input_labels", "output_labels"), given,
                              strict=True):
        first = list(getattr(models[0], attr))
        if explicit is not None:
            names.append(explicit)
            continue
        for label, model in zip(where[1:], models[1:], strict=True):
            if list(getattr(model, attr)) != first:
                raise ValueError(f"{label} has {attr} {list(getattr(model, attr))}, "
                                 f"{where[0]} has {first}: the modes must name their "
                                 "signals alike (or pass the names explicitly)")
        names.append(first)
    stacks = [[np.asarray(getattr(m, k), dtype=float) for m in models] for k in "ABC"]
    if shared:
        stacks = [stack[0] for stack in stacks]
    return (*stacks, 0 if common is None else common, names)


class MarkovJumpSystem:
    r"""Markov jump linear system with mode-dependent matrices.

    Parameters
    ----------
    A : array_like or sequence of control.StateSpace
        State matrix: one (n, n) array shared by all modes, or a sequence of N of them.
        Or the mode models themselves: a sequence of N python-control systems
        (``StateSpace``, or anything :func:`control.ss` converts, such as a
        ``TransferFunction``), or one for all modes; then ``B`` and ``C`` are taken from
        them and must not be given.  Such models must share a time base (python-control's
        rule: ``dt=None`` matches any), which ``dt`` (if given) must agree with; they must
        have zero feedthrough ``D`` (the model has none: ``y = C_i x + D_i w``, the ``D_i``
        of this class being noise); and their state, input and output names, unless
        given here, are taken from them and must agree across modes.
    B : array_like, optional
        Input matrix, (n, m), shared or per mode (required unless ``A`` holds models).
    C : array_like, optional
        Output (measurement) matrix, (p, n), shared or per mode (as ``B``).
    generator : array_like
        (N, N) matrix of the mode chain.  Continuous time: the rate matrix ``Q`` with
        ``Q[i, j] >= 0`` the rate of jumping from mode ``i`` to mode ``j`` and rows summing
        to 0.  Discrete time: the transition probability matrix, rows summing to 1.
    noise : array_like, optional
        Measurement-noise gain ``D_i`` (p, q): ``y = C_i x + D_i w``.  Default: no noise.
    process_noise : array_like, optional
        Process-noise gain ``G_i`` (n, g).  Default: none.
    disturbance : array_like, optional
        Gain ``E_i`` (n, l) of a known exogenous input ``d(t)``.  Default: none.
    dt : float or True, optional
        0 (default) for continuous time; a positive sample period or ``True`` for
        discrete time, as in python-control.  With python-control mode models the default
        is their time base.
    mode_names : sequence of str, optional
        Names of the N modes (default ``'0'``, ``'1'``, ...).
    states, inputs, outputs, disturbances : sequence of str, optional
        Signal names; defaults ``x[k]``, ``u[k]``, ``y[k]``, ``d[k]`` as in python-control.
    name : str, optional
        Name of the system.

    Attributes
    ----------
    nmodes, nstates, ninputs, noutputs, ndisturbances : int
        N, n, m, p, l.
    generator : ndarray
        The (read-only) generator or transition matrix.
    dt : float or True
        Sample period (0 for continuous time).
    A, B, C, noise, process_noise, disturbance : tuple of ndarray
        Per-mode matrices (read-only views).
    stacked : ModeArrays
        The same matrices stacked, each a read-only array of shape (N, rows, cols): the
        form every computation in mjls works on.
    gains : tuple of ndarray or None
        For a closed loop made by :meth:`feedback`, the gains ``K_i`` that closed it.

    Raises
    ------
    ValueError
        If the generator is not a valid rate (or transition) matrix, if any entry is NaN
        or infinite, or if shapes or numbers of modes disagree.  The message names the
        argument, the expected and the given value.

    Examples
    --------
    The adaptive-cruise-control error model of the source paper: the perception either
    misses the leader (mode 0, only relative speed is measured) or detects it (mode 1).

    >>> import numpy as np
    >>> import mjls
    >>> sys = mjls.MarkovJumpSystem(
    ...     A=[[0, 1], [0, 0]], B=[[0], [1]],
    ...     C=[np.diag([0, 1]), np.eye(2)],
    ...     generator=[[-4, 4], [0.5, -0.5]],
    ...     noise=[np.diag([1, 1]), np.diag([0.05, 0.5])],
    ...     mode_names=["misdetected", "detected"])
    >>> sys.nmodes, sys.nstates, sys.ninputs, sys.noutputs
    (2, 2, 1, 2)
    >>> sys.stationary_distribution()
    array([0.1111..., 0.8888...])

    The same system from python-control models, one per mode; :meth:`mode` is the way
    back.  (``sys[i]`` is not defined: in python-control ``sys[i, j]`` selects input and
    output channels, so a mode index there would read ambiguously.)

    >>> import control as ct
    >>> models = [ct.ss([[0, 1], [0, 0]], [[0], [1]], C, 0, states=["gap", "dv"])
    ...           for C in (np.diag([0, 1]), np.eye(2))]
    >>> sys = mjls.MarkovJumpSystem(models, generator=[[-4, 4], [0.5, -0.5]])
    >>> sys.state_labels, sys.mode(0).C.tolist()
    (('gap', 'dv'), [[0.0, 0.0], [0.0, 1.0]])
    """

    def __init__(
        self,
        A: ArrayLike,
        B: ArrayLike | None = None,
        C: ArrayLike | None = None,
        generator: ArrayLike | None = None,
        *,
        noise: ArrayLike | None = None,
        process_noise: ArrayLike | None = None,
        disturbance: ArrayLike | None = None,
        dt: float | bool = _MODELS_DT,
        mode_names: Sequence[str] | None = None,
        states: Sequence[str] | None = None,
        inputs: Sequence[str] | None = None,
        outputs: Sequence[str] | None = None,
        disturbances: Sequence[str] | None = None,
        name: str | None = None,
    ) -> None:
        models = _control_models(A)
        if models is not None:
            A, B, C, dt, (states, inputs, outputs) = _unpack_models(
                models, B, C, dt, (states, inputs, outputs))
        elif B is None or C is None:
            raise ValueError("B and C are required unless A holds python-control mode models")
        if generator is None:
            raise ValueError("generator is required (the (N, N) matrix of the mode chain)")
        dt = 0 if dt is _MODELS_DT else dt
        discrete = _is_discrete(dt)
        self.dt: float | bool = dt if dt is True else float(dt)
        self.generator = check_generator(generator, "generator", discrete=discrete)
        N = self.generator.shape[0]
        self._A = as_mode_stack(A, "A", N)
        n = self._A.shape[1]
        if self._A.shape[2] != n or n == 0:
            raise ValueError(
                f"A must be square (n, n) with n >= 1, got shape {self._A.shape[1:]}"
            )
        self._B = as_mode_stack(B, "B", N, (n, None))
        self._C = as_mode_stack(C, "C", N, (None, n))
        p = self._C.shape[1]
        self._D = self._optional(noise, "noise", N, p)
        self._G = self._optional(process_noise, "process_noise", N, n)
        self._E = self._optional(disturbance, "disturbance", N, n)
        self.mode_names = check_labels(
            mode_names, N, "mode_names", ""
        ) if mode_names is not None else tuple(str(i) for i in range(N))
        self.state_labels = check_labels(states, n, "states", "x")
        self.input_labels = check_labels(inputs, self._B.shape[2], "inputs", "u")
        self.output_labels = check_labels(outputs, p, "outputs", "y")
        self.disturbance_labels = check_labels(
            disturbances, self._E.shape[2], "disturbances", "d"
        )
        if name is not None and not isinstance(name, str):
            raise ValueError(f"name must be a string, got {name!r}")
        self.name = name
        self.gains: tuple[np.ndarray, ...] | None = None

    @staticmethod
    def _optional(value: ArrayLike | None, name: str, N: int, rows: int) -> np.ndarray:
        if value is None:
            stack = np.zeros((N, rows, 0))
            stack.setflags(write=False)
            return stack
        return as_mode_stack(value, name, N, (rows, None))

    # -- sizes and per-mode views ------------------------------------------------------
    nmodes = property(lambda self: self._A.shape[0], doc="Number of modes N.")
    nstates = property(lambda self: self._A.shape[1], doc="Number of states n.")
    ninputs = property(lambda self: self._B.shape[2], doc="Number of inputs m.")
    noutputs = property(lambda self: self._C.shape[1], doc="Number of outputs p.")
    ndisturbances = property(lambda self: self._E.shape[2], doc="Number of known inputs l.")
    A = property(lambda self: tuple(self._A), doc="Per-mode state matrices A_i.")
    B = property(lambda self: tuple(self._B), doc="Per-mode input matrices B_i.")
    C = property(lambda self: tuple(self._C), doc="Per-mode output matrices C_i.")
    noise = property(lambda self: tuple(self._D), doc="Per-mode measurement-noise gains D_i.")
    process_noise = property(lambda self: tuple(self._G), doc="Per-mode process-noise gains G_i.")
    disturbance = property(lambda self: tuple(self._E), doc="Per-mode disturbance gains E_i.")

    @property
    def stacked(self) -> ModeArrays:
        """The per-mode matrices stacked, read-only arrays of shape (N, rows, cols).

        Examples
        --------
        >>> import mjls
        >>> sys = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]], [[1, 0]],
        ...                             [[-1, 1], [1, -1]])
        >>> sys.stacked.B.shape
        (2, 2, 1)
        """
        return ModeArrays(self._A, self._B, self._C, self._D, self._G, self._E)

    def isctime(self) -> bool:
        """True for a continuous-time system (``dt == 0``)."""
        return self.dt is not True and self.dt == 0

    def isdtime(self) -> bool:
        """True for a discrete-time system (``dt > 0`` or ``True``)."""
        return not self.isctime()

    # -- the mode chain ------------------------------------------------------------------
    def stationary_distribution(self) -> np.ndarray:
        """Stationary distribution ``pi`` of the mode chain (``pi Q = 0`` or ``pi P = pi``).

        Returns
        -------
        ndarray, shape (N,)

        Raises
        ------
        ValueError
            If the chain has more than one stationary distribution (several closed
            communicating classes, decided from the graph of positive rates; the message
            names them).  The distribution is computed by GTH state reduction, accurate
            for every entry however small (``mjls._markov``).

        Examples
        --------
        >>> import mjls
        >>> sys = mjls.MarkovJumpSystem(-1, 1, 1, [[-4, 4], [0.5, -0.5]])
        >>> sys.stationary_distribution().round(4)
        array([0.1111, 0.8889])
        """
        return _markov.stationary_distribution(self.generator, self.mode_names)

    def with_generator(self, generator: ArrayLike) -> MarkovJumpSystem:
        """The same system with another generator (or transition matrix).

        Examples
        --------
        >>> import mjls
        >>> sys = mjls.MarkovJumpSystem(-1, 1, 1, [[-4, 4], [0.5, -0.5]])
        >>> sys.with_generator([[-4, 4], [3, -3]]).generator
        array([[-4.,  4.],
               [ 3., -3.]])
        """
        new = object.__new__(MarkovJumpSystem)
        new.__dict__.update(self.__dict__)
        Q = check_generator(generator, "generator", discrete=self.isdtime())
        if Q.shape != self.generator.shape:
            raise ValueError(
                f"generator must have shape {self.generator.shape}, got shape {Q.shape}"
            )
        new.generator = Q
        return new

    # -- python-control views ------------------------------------------------------------
    def mode(self, i: int) -> control.StateSpace:
        """The linear model of mode ``i`` as a :class:`control.StateSpace`.

        The feedthrough is zero; noise and disturbance gains are not part of it.

        Examples
        --------
        >>> import mjls
        >>> sys = mjls.MarkovJumpSystem(-1, 1, [[1], [2]], [[-1, 1], [1, -1]])
        >>> sys.mode(1).C
        array([[1.],
               [2.]])
        """
        import control

        i = check_mode(i, self.nmodes, "i")
        base = self.name or "mjls"
        return control.ss(
            self._A[i], self._B[i], self._C[i], np.zeros((self.noutputs, self.ninputs)),
            dt=self.dt, states=list(self.state_labels), inputs=list(self.input_labels),
            outputs=list(self.output_labels), name=f"{base}[{self.mode_names[i]}]",
        )

    def _check_gains(self, gains: ArrayLike, name: str = "gains") -> np.ndarray:
        return as_mode_stack(gains, name, self.nmodes, (self.ninputs, self.noutputs))

    def feedback(self, gains: ArrayLike) -> MarkovJumpSystem:
        r"""Close the loop with mode-dependent static output feedback ``u = K_i y``.

        The closed loop has state matrices ``A_i + B_i K_i C_i`` and process noise
        ``[B_i K_i D_i, G_i]`` (the measurement noise reaches the state through the gain).
        Its inputs are the disturbance inputs (``B = E``), its outputs the noise-free
        measurements ``C_i x``, and it carries no separate measurement noise.

        Parameters
        ----------
        gains : array_like
            One (m, p) gain for all modes or a sequence of N of them.  Sign convention:
            ``u = +K_i y`` (the paper's; note ``control.lqr`` returns ``K`` for
            ``u = -K x``).

        Returns
        -------
        MarkovJumpSystem
            The closed loop; its ``gains`` attribute holds the stacked ``K_i``.

        Examples
        --------
        >>> import numpy as np, mjls
        >>> sys = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]], np.eye(2),
        ...                             [[-1, 1], [1, -1]], noise=0.1 * np.eye(2))
        >>> cl = sys.feedback([[-1, -2]])
        >>> cl.A[0]
        array([[ 0.,  1.],
               [-1., -2.]])
        >>> cl.process_noise[0].shape
        (2, 2)
        """
        K = self._check_gains(gains)
        Acl = self._A + self._B @ K @ self._C
        W = np.concatenate([self._B @ K @ self._D, self._G], axis=2)
        cl = MarkovJumpSystem(
            Acl, self._E, self._C, self.generator, process_noise=W,
            disturbance=self._E, dt=self.dt, mode_names=self.mode_names,
            states=self.state_labels, inputs=self.disturbance_labels,
            outputs=self.output_labels, disturbances=self.disturbance_labels,
            name=f"{self.name}-closed-loop" if self.name else None,
        )
        cl.gains = tuple(K)
        return cl

    # -- display ---------------------------------------------------------------------------
    def _header(self) -> str:
        time = "continuous-time" if self.isctime() else f"discrete-time (dt={self.dt})"
        label = f" {self.name!r}" if self.name else ""
        counts = [plural(self.nmodes, "mode"), plural(self.nstates, "state"),
                  plural(self.ninputs, "input"), plural(self.noutputs, "output")]
        if self.ndisturbances:
            counts.append(plural(self.ndisturbances, "disturbance"))
        return f"MarkovJumpSystem{label}: {time}, " + ", ".join(counts)

    def describe(self, full: bool = False, html: bool = False) -> str:
        """The system as text (or HTML): sizes, signal names, the chain, the matrices.

        A matrix equal in every mode is shown once, under "all modes"; the others under
        each mode.  Unless ``full``, a system with more than :data:`DISPLAY_ENTRIES`
        numbers to show (generator and matrices) is summarised by the matrices' shapes
        (and the generator, up to :data:`SUMMARY_MODES` modes):
        ``repr(sys)`` and the notebook view are ``describe()`` and ``describe(html=True)``.

        Parameters
        ----------
        full : bool, optional
            Show every matrix whatever the size (default False).
        html : bool, optional
            HTML for a notebook instead of plain text (default False).

        Returns
        -------
        str

        Examples
        --------
        >>> import numpy as np, mjls
        >>> sys = mjls.MarkovJumpSystem(np.eye(8), np.ones((8, 1)), np.eye(8),
        ...                             [[-1, 1], [1, -1]], noise=[np.eye(8), 2 * np.eye(8)])
        >>> for line in sys.describe().splitlines()[-3:]:
        ...     print(line)
          all modes: A (8, 8), B (8, 1), C (8, 8)
          per mode: noise (8, 8)
          (268 numbers: sys.describe(full=True) shows them)
        >>> len(sys.describe(full=True).splitlines())
        34
        """
        full = check_flag(full, "full")
        groups = self._groups()
        shown = self.generator.size + sum(M.size for _, mats in groups for _, M in mats)
        summary = not full and shown > DISPLAY_ENTRIES
        kind = "generator" if self.isctime() else "transition matrix"
        if check_flag(html, "html"):
            return self._html(kind, groups, shown if summary else None)
        lines = [self._header()]
        lines += [f"  {what}: {_names(names, summary)}" for what, names in self._labels()]
        with np.printoptions(precision=4, suppress=True):
            if summary:
                shapes = self._shapes(groups)
                if self.nmodes <= SUMMARY_MODES:
                    lines += [f"  {kind}:", _indent(str(self.generator), 4)]
                    shapes = shapes[1:]
                lines += [f"  {title}: {shape}" for title, shape in shapes]
                lines.append(f"  ({shown} numbers: sys.describe(full=True) shows them)")
                return "\n".join(lines)
            lines += [f"  {kind}:", _indent(str(self.generator), 4)]
            for title, mats in groups:
                lines.append(f"  {title}:")
                blocks = [_text_block(f"{label} = ", M) for label, M in mats]
                lines.extend(_indent(row, 4) for row in _side_by_side(blocks, width=84))
        return "\n".join(lines)

    def __repr__(self) -> str:
        return self.describe()

    def _labels(self) -> list[tuple[str, tuple[str, ...]]]:
        return [("states", self.state_labels), ("inputs", self.input_labels),
                ("outputs", self.output_labels)]

    def _matrices(self):
        return [("A", self._A), ("B", self._B), ("C", self._C), ("noise", self._D),
                ("process_noise", self._G), ("disturbance", self._E)]

    def _groups(self) -> list[tuple[str, list[tuple[str, np.ndarray]]]]:
        """``("all modes", shared)`` then ``("mode i ('name')", own)`` for each mode."""
        present = [(k, S) for k, S in self._matrices() if S.shape[1] and S.shape[2]]
        shared = {k for k, S in present if self.nmodes > 1 and np.all(S == S[0])}
        groups = [("all modes", [(k, S[0]) for k, S in present if k in shared])]
        groups += [(f"mode {i} ({self.mode_names[i]!r})",
                    [(k, S[i]) for k, S in present if k not in shared])
                   for i in range(self.nmodes)]
        return [(title, mats) for title, mats in groups if mats]

    def _shapes(self, groups) -> list[tuple[str, str]]:
        """The summary: the chain's shape, then the shared and the per-mode matrices'."""
        shared = groups[0][1] if groups and groups[0][0] == "all modes" else []
        own = next((mats for title, mats in groups if title != "all modes"), [])
        out = [("generator" if self.isctime() else "transition matrix",
                str(self.generator.shape))]
        out += [(title, ", ".join(f"{k} {M.shape}" for k, M in mats))
                for title, mats in [("all modes", shared), ("per mode", own)] if mats]
        return out

    def _html(self, kind: str, groups, summary: int | None) -> str:
        """The HTML view: each matrix a bracketed table of right-aligned numbers.

        All styling is inline, so the layout is the same in Jupyter and in a documentation
        theme; colours follow the surrounding text (``currentColor``) for dark themes.
        """
        labels = "".join(
            f"<div>{what}: {_html_text(_names(names, summary is not None)) or '(none)'}</div>"
            for what, names in self._labels())
        if summary is not None:
            shapes = self._shapes(groups)
            rows = []
            if self.nmodes <= SUMMARY_MODES:
                rows, shapes = [_html_row([(kind, self.generator)])], shapes[1:]
            rows += [f"<div>{_html_text(title)}: {_html_text(shape)}</div>"
                     for title, shape in shapes]
            rows.append(f"<div>({summary} numbers: <code>sys.describe(full=True, "
                        "html=True)</code> shows them)</div>")
        else:
            rows = [_html_row([(kind, self.generator)])]
            rows += [f"<div style='margin-top:0.6em'>{_html_text(title)}</div>"
                     + _html_row(mats) for title, mats in groups]
        return (f"<div class='mjls-system' style='line-height:1.3'>"
                f"<div style='font-weight:bold'>{_html_text(self._header())}</div>"
                f"{labels}{''.join(rows)}</div>")

    def _repr_html_(self) -> str:
        return self.describe(html=True)

    def _repr_latex_(self) -> str | None:
        def mat(M: np.ndarray) -> str:
            rows = [" & ".join(f"{v:.4g}" for v in row) for row in M]
            return r"\begin{bmatrix}" + r" \\ ".join(rows) + r"\end{bmatrix}"

        groups = self._groups()
        if self.generator.size + sum(M.size for _, m in groups for _, M in m) \
                > DISPLAY_ENTRIES:
            return None  # too large to typeset: the text and HTML views summarise it
        symbols = {"A": "A", "B": "B", "C": "C", "noise": "D",
                   "process_noise": "G", "disturbance": "E"}
        parts = [rf"Q = {mat(self.generator)}" if self.isctime()
                 else rf"P = {mat(self.generator)}"]
        for title, mats in groups:
            sub = "" if title == "all modes" else title.split()[1]
            terms = [(rf"{symbols[k]}_{{{sub}}}" if sub else rf"{symbols[k]}_i")
                     + f" = {mat(M)}" for k, M in mats]
            parts.append(r",\; ".join(terms)
                         + (r"\quad\text{(all modes)}" if not sub else ""))
        return "$$" + r" \\ ".join(parts) + "$$"


def _names(names: tuple[str, ...], short: bool) -> str:
    """Signal names as a list; in a summary, more than eight are elided in the middle."""
    if short and len(names) > 8:
        return f"[{', '.join(map(repr, names[:3]))}, ..., {names[-1]!r}] ({len(names)})"
    return str(list(names))


def _html_text(text: object) -> str:
    import html

    return html.escape(str(text))


_CELL = ("padding:0.05em 0.45em;text-align:right;border:none;background:transparent;"
         "font-family:ui-monospace,SFMono-Regular,Menlo,Consolas,monospace;"
         "white-space:nowrap")
_BRACKET = "width:0.3em;padding:0;background:transparent;border:1.5px solid currentColor;"


def _html_matrix(M: np.ndarray) -> str:
    """A matrix as a table between square brackets, four significant digits."""
    rows = len(M)
    left = (f"<td rowspan='{rows}' style='{_BRACKET}border-right:none'></td>")
    right = (f"<td rowspan='{rows}' style='{_BRACKET}border-left:none'></td>")
    body = "".join(
        "<tr style='background:transparent'>" + (left if k == 0 else "")
        + "".join(f"<td style='{_CELL}'>{v + 0.0:.4g}</td>" for v in row)
        + (right if k == 0 else "") + "</tr>"
        for k, row in enumerate(M)
    )
    return ("<table style='display:inline-table;border-collapse:separate;border-spacing:0;"
            "border:none;margin:0.15em 0;vertical-align:middle;width:auto'>"
            f"<tbody>{body}</tbody></table>")


def _html_row(named: list[tuple[str, np.ndarray]]) -> str:
    """Matrices side by side, each after its name; the row wraps when it is too wide."""
    items = "".join(
        "<div style='display:flex;align-items:center;gap:0.4em'>"
        f"<span>{_html_text(name)} =</span>{_html_matrix(M)}</div>"
        for name, M in named
    )
    return ("<div style='display:flex;flex-wrap:wrap;align-items:center;"
            f"gap:0.3em 1.5em;margin-left:1em'>{items}</div>")


def plural(k: int, noun: str) -> str:
    return f"{k} {noun}{'' if k == 1 else 's'}"


def _text_block(prefix: str, M: np.ndarray) -> list[str]:
    """The lines of ``prefix`` followed by a printed matrix, later lines aligned under it."""
    rows = str(M).splitlines()
    return [prefix + rows[0]] + [" " * len(prefix) + row for row in rows[1:]]


def _side_by_side(blocks: list[list[str]], width: int, gap: int = 3) -> list[str]:
    """Text blocks next to each other, as many to a row as fit in ``width`` characters."""
    rows: list[list[list[str]]] = []
    used = width + 1
    for block in blocks:
        size = max(map(len, block))
        if rows and used + gap + size <= width:
            rows[-1].append(block)
            used += gap + size
        else:
            rows.append([block])
            used = size
    out = []
    for row in rows:
        sizes = [max(map(len, block)) for block in row]
        height = max(map(len, row))
        for k in range(height):
            parts = [(block[k] if k < len(block) else "").ljust(size)
                     for block, size in zip(row, sizes, strict=True)]
            out.append((" " * gap).join(parts).rstrip())
    return out


def _indent(text: str, spaces: int) -> str:
    pad = " " * spaces
    return "\n".join(pad + line for line in text.splitlines())


def check_system(value: Any, name: str = "sys", *, time: str | None = None) -> Any:
    """Return ``value`` if it is a :class:`MarkovJumpSystem`, else raise ``ValueError``.

    ``time`` is ``None`` (either domain), ``"continuous"`` (``dt = 0``) or ``"discrete"``
    (``dt > 0`` or ``True``); ``why`` texts are the caller's business, the domain check is
    here once.
    """
    if not isinstance(value, MarkovJumpSystem):
        raise ValueError(f"{name} must be a MarkovJumpSystem, got {type(value).__name__}")
    if time == "continuous" and not value.isctime():
        raise ValueError(
            f"{name} must be a continuous-time system (dt = 0), got dt = {value.dt!r}"
        )
    if time == "discrete" and not value.isdtime():
        raise ValueError(
            f"{name} must be a discrete-time system (dt > 0), got dt = {value.dt!r}"
        )
    if time not in (None, "continuous", "discrete"):
        raise ValueError(f"time must be None, 'continuous' or 'discrete', got {time!r}")
    return value
