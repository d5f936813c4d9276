r"""Monte Carlo simulation of Markov jump linear systems, exact at the sample times.

What is sampled
---------------
In continuous time the mode :math:`r(t)` is a Markov chain with generator :math:`Q`.  It is
sampled exactly: in mode :math:`i` the chain stays for an exponential time of rate
:math:`q_i = -q_{ii}` and then jumps to :math:`j \ne i` with probability
:math:`q_{ij} / q_i` (the jump chain; Norris, *Markov Chains*, 1997, section 2.6).  Between
two jumps the state obeys a linear SDE with constant coefficients,

.. math::

    dx = (A_i x + B_i u + E_i d)\,dt + G_i\,dw ,

whose solution over a time :math:`s` with :math:`u, d` held constant is Gaussian,

.. math::

    x(s) = e^{A_i s} x(0) + \int_0^s e^{A_i r}\,dr\,(B_i u + E_i d) + v, \qquad
    v \sim N\Big(0, \Sigma_i(s)\Big), \quad
    \Sigma_i(s) = \int_0^s e^{A_i r} G_i G_i^T e^{A_i^T r}\,dr .

All three terms come out of one matrix exponential (Van Loan, *Computing integrals
involving the matrix exponential*, IEEE TAC 23(3), 1978), evaluated only over intervals
short enough for its blocks to stay bounded and composed by the semigroup law of the
affine Gaussian maps, so that stiff modes (any :math:`|\lambda| h`) stay exact
(:mod:`mjls.simulation.flow`).  Defective :math:`A_i` and singular
:math:`\Sigma_i` need no special care: the covariance is factored by a symmetric eigenvalue
decomposition with round-off negatives clipped to zero, not by a Cholesky factorisation.
So the statistics at the requested times carry no discretisation error at all: only
Monte Carlo error.

Steps without a jump (most of them) reuse per-mode operators computed once per step
length.  A step in which a path's chain jumps is cut at the jump times; the exact flows of
the pieces compose into one affine map plus one Gaussian term whose covariance accumulates
those of the pieces, so every step of every path uses one normal draw.  The maps of the
pieces, of random lengths, are compositions of tabulated maps over the base-256 digits of
the lengths (the semigroup property) rather than one ``expm`` call each.  The expected
number of jumps is bounded before the start (:data:`MAX_JUMPS`).

The measurement and the controller
----------------------------------
With a :class:`Controller` the open-loop system is simulated under sampled-data control:
at each sample time :math:`t_k` the controller sees, for all paths at once,

.. math::

    y_k = C_{r(t_k)} x(t_k) + D_{r(t_k)}\,\xi_k / \sqrt{h}, \qquad \xi_k \sim N(0, I),

and the mode flags :math:`r(t_k)`; its output :math:`u_k` is held over
:math:`[t_k, t_k + h)` (zero-order hold).  The :math:`1/\sqrt{h}` is the paper's white-noise
measurement (:math:`y\,dt = C x\,dt + D\,dw`) averaged over one sample period: the
average of white noise of intensity :math:`D D^T` over a window of length :math:`h` has
covariance :math:`D D^T / h` (theory notes, section 6).  With ``u = K y`` this loop tends
to the closed loop :meth:`MarkovJumpSystem.feedback` as :math:`h \to 0`.  The option
``measurement="sampled"`` instead draws :math:`D_i \xi_k` (a sensor with unit-variance
samples), a much quieter model that the paper does not use.

Discrete time (``dt > 0``) runs the recursion
:math:`x_{k+1} = A_i x_k + B_i u_k + E_i d_k + G_i w_k`, :math:`r_{k+1} \sim P_{r_k, \cdot}`,
with :math:`y_k = C_i x_k + D_i w'_k` (both measurement options coincide there).

Reproducibility and scale-out
-----------------------------
Paths are grouped in blocks of :data:`PATHS_PER_STREAM`; block ``b`` draws from its own
streams, children of one :class:`numpy.random.SeedSequence` with spawn keys ``(0, b, s)``
(numpy's scheme for independent parallel streams).  Normal draws are made for
:data:`STEPS_PER_DRAW` grid steps at a time and the chain's holding times and destinations
for :data:`JUMPS_PER_DRAW` jumps at a time, both per block.  A block therefore sees the same
numbers whichever chunk or worker simulates it, and results are bit-for-bit identical
whatever ``chunk_size`` and ``executor``.  Chunks go to any :class:`concurrent.futures.Executor`,
for example a :class:`~concurrent.futures.ProcessPoolExecutor` or the executor of a
``dask.distributed`` client (``client.get_executor()``).  For process-based executors
everything a chunk needs is pickled: controllers and event predicates must be picklable
(module-level functions or classes, not lambdas or closures).  A callable disturbance is
evaluated on the time grid before dispatch and need not be picklable.  If a chunk fails or
the run is interrupted (Ctrl-C), the chunks not yet started are cancelled.

The generator of every stream is numpy's default (PCG64).

The parts
---------
:mod:`~mjls.simulation.controller` (the controller interface), :mod:`~mjls.simulation.flow`
(the exact flow between jumps, on :mod:`mjls._vanloan`), :mod:`~mjls.simulation.chain`
(the chain inside the engine), :mod:`~mjls.simulation.streams` (the random streams),
:mod:`~mjls.simulation.engine` (the step loop of one chunk, on one BLAS thread:
:mod:`mjls._threads`),
:mod:`~mjls.simulation.result` (the result object) and :mod:`~mjls.simulation.driver`
(:func:`simulate`: checks, chunks, executors).
"""


from .controller import Controller, StaticGain
from .driver import (
    DEFAULT_CHUNK_PATHS,
    EXECUTOR_CHUNKS,
    MAX_JUMPS,
    SPACING_RTOL,
    simulate,
)
from .result import SimulationResult
from .streams import JUMPS_PER_DRAW, PATHS_PER_STREAM, STEPS_PER_DRAW

__all__ = ["Controller", "SimulationResult", "StaticGain", "simulate"]
__all__ += ["DEFAULT_CHUNK_PATHS", "EXECUTOR_CHUNKS", "JUMPS_PER_DRAW", "MAX_JUMPS",
            "PATHS_PER_STREAM", "SPACING_RTOL", "STEPS_PER_DRAW"]
