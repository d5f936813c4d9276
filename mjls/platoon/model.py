r"""The platoon error model: K followers behind one leader, each with its own perception.

Car 0 is the leader, cars 1..K follow in a line; follower k keeps the desired gap of
:data:`~mjls.acc.model.DESIRED_GAP` metres to car k - 1.  Every car is a double integrator
(the source paper, Section 4, eqs. (46)-(47)), so follower k's error state is the ACC error
state relative to its predecessor,

.. math::

    x_{1,k} = p_k - p_{k-1} + 5, \qquad x_{2,k} = v_k - v_{k-1}, \qquad
    \dot x_{1,k} = x_{2,k}, \quad \dot x_{2,k} = a_k - a_{k-1},

with :math:`a_k = u_k` the follower's commanded acceleration and :math:`a_0 = d` the leader's
(the disturbance).  The relative speed of follower k therefore depends on its
predecessor's input: ``B`` has :math:`+1` at (row :math:`x_{2,k}`, column :math:`u_k`) and
:math:`-1` at (row :math:`x_{2,k}`, column :math:`u_{k-1}`), and only follower 1 sees the
disturbance directly (``E`` = :math:`-1` at row :math:`x_{2,1}`).  The state is ordered
follower by follower, ``[x_{1,1}, x_{2,1}, x_{1,2}, ...]`` (n = 2K, m = K).

Each follower perceives its predecessor as the ACC car perceives the leader (paper eqs.
(51)-(53)): ``y_k = C_{i_k} x_k + D_{i_k} w_k`` with ``i_k = 0`` misdetected (the gap channel
drops out, :math:`C_0 = \mathrm{diag}(0, 1)`, :math:`D_0 = I`) and ``i_k = 1`` detected
(:math:`C_1 = I`, :math:`D_1 = \mathrm{diag}(0.05, 0.5)`), its flag on its own chain with
the paper's rates and independent of the others.  The system's chain is the
:func:`~mjls.product_chain` of the K vehicle chains: N = 2^K joint modes, follower 1's flag
the slowest factor.  With K = 1 the model is :func:`mjls.acc.acc_system` itself.

V2V (cooperative ACC).  With ``v2v=True`` each follower also receives its predecessor's
acceleration over a radio link, which perception errors do not affect, and adds it, scaled
by ``v2v_gain``, to its own command: :math:`a_k = u_k + g\,a_{k-1}`.  The feedforward is part
of the plant, so :math:`a = T u + s\,d` with :math:`T_{kj} = g^{k-j}` (j <= k) and
:math:`s_k = g^k`, and :math:`\dot x_{2,k} = a_k - a_{k-1}` fills the lower triangle of ``B``.
With ``g = 1`` the leader's acceleration no longer reaches any gap error (``E = 0``):
the ideal, delay-free limit of cooperative driving.

Sign convention: as in :mod:`mjls.acc.model`, follower k's gap is ``5 - x_{1,k}`` metres
(positive while behind), its gap error ``-x_{1,k}``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg

from .._validation import check_flag, check_int, check_positive
from ..acc.model import INITIAL_STATE, NOISE_GAINS, Scenario, acc_system, get_scenario
from ..chains import ProductChain, product_chain
from ..model import MarkovJumpSystem

__all__ = [
    "MAX_VEHICLES",
    "gap_output",
    "initial_mode",
    "initial_state",
    "platoon_chain",
    "platoon_model",
    "scenario_of",
    "transfer_matrices",
]

#: Most followers a platoon model is built for: 2^10 = 1024 joint modes, the size limit
#: of :func:`mjls.product_chain`.
MAX_VEHICLES = 10

_C = (np.diag([0.0, 1.0]), np.eye(2))


def scenario_of(scenario: Any) -> Scenario:
    """The ACC scenario (number 1, 2, 3 or a :class:`~mjls.acc.model.Scenario`) of a study.

    Examples
    --------
    >>> from mjls.platoon import scenario_of
    >>> scenario_of(3).misdetection
    'high'
    """
    return scenario if isinstance(scenario, Scenario) else get_scenario(scenario)


def platoon_chain(vehicles: int, generator: Any) -> ProductChain:
    """The joint perception chain of ``vehicles`` followers, each on ``generator``.

    Examples
    --------
    >>> from mjls.acc import LOW_MISDETECTION
    >>> from mjls.platoon import platoon_chain
    >>> chain = platoon_chain(2, LOW_MISDETECTION)
    >>> chain.mode_names[:2]
    ('misdetected|misdetected', 'misdetected|detected')
    """
    K = check_int(vehicles, "vehicles", 1, MAX_VEHICLES)
    car = acc_system(generator)
    return product_chain(*([car] * K))


def transfer_matrices(vehicles: int, v2v_gain: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``(T, s)`` with the accelerations ``a = T u + s d`` of the followers (module docstring).

    Examples
    --------
    >>> from mjls.platoon import transfer_matrices
    >>> T, s = transfer_matrices(3, 0.5)
    >>> T[2], s
    (array([0.25, 0.5 , 1.  ]), array([0.5  , 0.25 , 0.125]))
    """
    K = check_int(vehicles, "vehicles", 1, MAX_VEHICLES)
    g = float(v2v_gain)
    power = np.subtract.outer(np.arange(K), np.arange(K))
    T = np.where(power >= 0, g ** np.clip(power, 0, None), 0.0)
    return T, g ** np.arange(1, K + 1)


def platoon_model(
    vehicles: int = 3, scenario: Any = 1, *, v2v: bool = False, v2v_gain: float = 1.0,
) -> MarkovJumpSystem:
    """The platoon error model as a continuous-time Markov jump linear system.

    Parameters
    ----------
    vehicles : int
        Number of followers K, 1 to :data:`MAX_VEHICLES`.
    scenario : int or Scenario
        ACC scenario (:func:`mjls.acc.get_scenario`) whose perception generator every
        follower's chain has: 1 and 2 low, 3 high misdetection rate.
    v2v : bool
        Whether each follower adds its predecessor's acceleration received over V2V.
    v2v_gain : float
        Feedforward gain ``g`` of the V2V acceleration, in [0, 1] (used only with ``v2v``).

    Returns
    -------
    MarkovJumpSystem
        n = 2K states ``x1[k]``, ``x2[k]``; m = K inputs ``u[k]``; p = 2K outputs; one
        disturbance ``d`` (leader acceleration); N = 2^K modes ``"detected|misdetected|..."``.

    Examples
    --------
    >>> from mjls.platoon import platoon_model
    >>> sys = platoon_model(2)
    >>> sys.nstates, sys.ninputs, sys.nmodes
    (4, 2, 4)
    >>> sys.B[0]
    array([[ 0.,  0.],
           [ 1.,  0.],
           [ 0.,  0.],
           [-1.,  1.]])
    >>> sys.C[1]
    array([[0., 0., 0., 0.],
           [0., 1., 0., 0.],
           [0., 0., 1., 0.],
           [0., 0., 0., 1.]])
    """
    K = check_int(vehicles, "vehicles", 1, MAX_VEHICLES)
    chain = platoon_chain(K, scenario_of(scenario).generator)
    g = _v2v_gain(v2v, v2v_gain)
    T, s = transfer_matrices(K, g)
    # a_k - a_{k-1}: the previous row of (T, s), the leader's acceleration d before row 0
    dT = T - np.vstack([np.zeros((1, K)), T[:-1]])
    ds = s - np.concatenate([[1.0], s[:-1]])
    B = np.zeros((2 * K, K))
    E = np.zeros((2 * K, 1))
    B[1::2], E[1::2, 0] = dT, ds
    A = np.kron(np.eye(K), [[0.0, 1.0], [0.0, 0.0]])
    C = [scipy.linalg.block_diag(*(_C[f] for f in row)) for row in chain.factors]
    D = [scipy.linalg.block_diag(*(NOISE_GAINS[f] for f in row)) for row in chain.factors]
    one = K == 1
    return MarkovJumpSystem(
        A, B, C, chain.generator, noise=D, disturbance=E, mode_names=chain.mode_names,
        states=("x1", "x2") if one else [f"x{j}[{k}]" for k in range(1, K + 1) for j in (1, 2)],
        inputs=("u",) if one else [f"u[{k}]" for k in range(1, K + 1)],
        outputs=("y1", "y2") if one else [f"y{j}[{k}]" for k in range(1, K + 1)
                                          for j in (1, 2)],
        disturbances=("d",), name="acc" if one and not v2v else f"platoon-{K}",
    )


def _v2v_gain(v2v: Any, gain: Any) -> float:
    if not check_flag(v2v, "v2v"):
        return 0.0
    g = check_positive(gain, "v2v_gain", allow_zero=True)
    if g > 1.0:
        raise ValueError(f"v2v_gain must lie in [0, 1], got {g}")
    return g


def gap_output(vehicles: int, follower: int) -> np.ndarray:
    """Performance output ``(1, 2K)`` selecting follower ``follower``'s (1-based) gap error.

    It reads ``-x_{1,k}``, the gap error in the package's sign convention.

    Examples
    --------
    >>> from mjls.platoon import gap_output
    >>> gap_output(2, 2)
    array([[ 0.,  0., -1.,  0.]])
    """
    K = check_int(vehicles, "vehicles", 1, MAX_VEHICLES)
    k = check_int(follower, "follower", 1, K)
    out = np.zeros((1, 2 * K))
    out[0, 2 * (k - 1)] = -1.0
    return out


def initial_state(vehicles: int) -> np.ndarray:
    """Error state at t = 0: follower 1 as the ACC car, the others at their set points.

    Follower 1 starts 10 m behind the leader at 1 m/s (the paper's Section 5), every other
    follower 5 m behind its predecessor at its speed.

    Examples
    --------
    >>> from mjls.platoon import initial_state
    >>> initial_state(3)
    array([-5., -4.,  0.,  0.,  0.,  0.])
    """
    K = check_int(vehicles, "vehicles", 1, MAX_VEHICLES)
    return np.concatenate([INITIAL_STATE, np.zeros(2 * (K - 1))])


def initial_mode(vehicles: int) -> int:
    """Joint mode at t = 0: every follower detects its predecessor (the last mode).

    Examples
    --------
    >>> from mjls.platoon import initial_mode
    >>> initial_mode(3)
    7
    """
    return 2 ** check_int(vehicles, "vehicles", 1, MAX_VEHICLES) - 1
