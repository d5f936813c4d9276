r"""Perception error models from data: logs, estimators and generator boxes.

The package holds one idea per module: :mod:`~mjls.identification.log` (the
:class:`PerceptionLog` and its checks, synthetic event logs),
:mod:`~mjls.identification.load` (reading CSV), :mod:`~mjls.identification.generator`
(the estimators of the generator), :mod:`~mjls.identification.noise` (the noise
intensities) and :mod:`~mjls.identification.box` (boxes of generators).

The source paper takes the misdetection generator :math:`Q` and the noise intensities
:math:`D_i D_i^T` as known and names this as its main limitation (its concluding
section).  This module estimates both from a *perception log* and turns the statistical
uncertainty into a box of generators over which a design can be made robust.

The perception error model
--------------------------
A detector is in mode :math:`r(t)` (for the adaptive cruise control of the paper:
0 = leader misdetected, 1 = detected), a continuous-time Markov chain with generator
:math:`Q`, ``Q[i, j]`` the rate of jumping from mode ``i`` to mode ``j``.  Its output is
:math:`y = C_i x + D_i \omega` (the paper's model (1); for the ACC (51)-(53)) with white
noise :math:`\omega`.  A sensor sampled every :math:`h` seconds reports the average of
:math:`y` over the sample, so (the noise convention of the theory page) the noise of one
sample is Gaussian with covariance :math:`D_i D_i^T / h`: the *intensity*
:math:`R_i = D_i D_i^T` is the per-sample covariance times :math:`h`.

The log
-------
:class:`PerceptionLog` holds ``time`` (T,), ``mode`` (T,) and optionally ``measurement``
(p, T) and ``truth`` (n, T) (signals along the first axis, time along the second, as in
python-control).  Two readings of the same table are supported:

* a *sampled* log: a sample every ``h`` seconds (uniform times), the mode being the
  detector's flag at that sample;
* an *event* log: one row per change of mode, with the mode held until the next row and
  the last row closing the observation window (the jump times are observed exactly).

:func:`load_log` reads either from a CSV file (one row per sample; columns named by the
caller) and :meth:`PerceptionLog.to_csv` writes one.  Synthetic logs come from the Monte
Carlo engine: :meth:`PerceptionLog.from_simulation` turns a path of :func:`mjls.simulate`
(run with a controller, so that the outputs are the corrupted measurements the controller
saw) into a sampled log, and :func:`simulate_jumps` draws an event log.

Estimating the generator
------------------------
*Event log* (``observation='continuous'``).  With :math:`N_{ij}` the number of observed
``i -> j`` jumps and :math:`T_i` the total time spent in mode ``i``, the log-likelihood
:math:`\sum_{i \ne j} N_{ij} \log q_{ij} - q_{ij} T_i` is maximised in closed form by
:math:`\hat q_{ij} = N_{ij} / T_i` (Albert 1962; Guttorp 1995, ch. 3).  Its
observed Fisher information is :math:`N_{ij} / q_{ij}^2`, so
:math:`\mathrm{var}\,\hat q_{ij} \approx \hat q_{ij}^2 / N_{ij}` and, on the log scale,
:math:`\mathrm{var} \log \hat q_{ij} \approx 1 / N_{ij}`.  The interval
:math:`\hat q_{ij} \exp(\pm z / \sqrt{N_{ij}})` is used (it stays positive).

*Sampled log* (``observation='sampled'``).  Consecutive samples are draws of the
transition matrix :math:`P(h) = e^{Qh}`; with :math:`n_{ij}` the number of consecutive
pairs ``(i, j)`` the log-likelihood is :math:`\sum_{ij} n_{ij} \log [e^{Qh}]_{ij}`
(Bladt and Sørensen 2005).  It is maximised over the log-rates :math:`\theta_{ij} = \log
q_{ij}` by L-BFGS-B with the exact gradient (the adjoint of the Fréchet derivative of the
matrix exponential), started from the matrix logarithm of the empirical transition
matrix projected onto generators (negative off-diagonal rates raised to a floor, the
diagonal reset to minus the row sum), or, when that logarithm is not a real matrix, from
the jump-count estimate :math:`n_{ij} / (h \sum_j n_{ij})`.  Intervals come from the
observed information (forward differences of the exact gradient in :math:`\theta`, again on
the log scale) or from a seeded parametric bootstrap.  A log so coarsely sampled that the
fitted chain forgets its mode within one sample is refused: the fit must beat the best
memoryless chain (independent modes at every sample, :math:`P = \mathbf 1 \pi^T`) in a
likelihood-ratio test at significance ``MEMORY_ALPHA`` and must not run to the boundary
``RATE_CEILING / h`` (the criterion is stated in :mod:`mjls.identification.generator`).

A rate never observed in an event log is estimated as 0, and so is a sampled rate whose
estimate reaches the floor ``RATE_FLOOR / duration``; its interval is
:math:`[0, -\log(\alpha/2) / T_i]`, the exact (Garwood 1936) Poisson upper bound for zero
events in the exposure :math:`T_i`.  (A rate that is exactly zero can still show a few
``i -> j`` pairs in a sampled log, two jumps within one sample; it then gets a small
positive estimate whose log-scale interval excludes 0.  Check ``counts`` when a rate may
be structurally zero.)  Intervals are per rate: for a box that covers all
``k`` rates at once with probability at least about ``confidence``, pass
``simultaneous=True`` (Bonferroni: each rate at level ``1 - (1 - confidence) / k``).

Estimating the noise
--------------------
With ground truth, the residuals :math:`e_k = y_k - C_{r_k} x_k` of the :math:`n_i`
samples in mode ``i`` are independent :math:`N(0, R_i / h)`, so
:math:`\hat R_i = (h / n_i) \sum_k e_k e_k^T` is the maximum-likelihood intensity and
:math:`n_i \hat R_{i,jj} / R_{i,jj} \sim \chi^2(n_i)` gives exact intervals for its
diagonal.

Designs that survive a wrong generator
--------------------------------------
A :class:`GeneratorBox` holds elementwise bounds on the off-diagonal rates.  Every
generator whose rates lie in the box is a convex combination of the box's vertices, and
the generator is affine in the rates.  The synthesis conditions of the paper are affine in
:math:`Q` once the decision variables are fixed: with :math:`S_i = P_i^{-1}` the condition
(paper eq. 18, 23)

.. math::

    S_i A_i^T + A_i S_i + C_i^T F_i^T B_i^T + B_i F_i C_i
    + S_i \Big[\sum_j q_{ij} S_j^{-1}\Big] S_i < 0

is affine in row ``i`` of :math:`Q`, and the LMI (24) is equivalent to it by a Schur
complement for every generator.  If the LMIs hold at every vertex with *common*
:math:`S, F, Y`, then (23) holds at every vertex, hence (a convex combination of negative
definite matrices being negative definite) at every generator of the box, hence (24)
holds there too: the common gains :math:`K_i = F_i Y_i^{-1}` and the common Lyapunov
matrices :math:`P_i = S_i^{-1}` certify mean-square stability (and, for PGC, the decay
rate) over the whole box.  The same holds for the PGC constraints, whose other terms do
not involve :math:`Q`.  This is the polytopic-uncertainty argument of Boyd, El Ghaoui,
Feron and Balakrishnan (1994, ch. 5) applied to the mode-coupling term.
``mjls.ssc_synthesis`` and ``mjls.pgc_synthesis`` take the vertices through their
``generators=`` keyword, for example
``mjls.pgc_synthesis(sys.with_generator(box.nominal), 0.8, 0.1, 1, generators=box.vertices())``.

Because mode ``i``'s condition involves only row ``i`` of :math:`Q` and the box is a
product of per-row boxes, it suffices that every corner of every row's box appears in
*some* vertex generator: :meth:`GeneratorBox.vertices` with ``by_row=True`` returns
:math:`\max_i 2^{k_i}` generators instead of :math:`2^{\sum_i k_i}` (``k_i`` uncertain
rates in row ``i``); the synthesis imposes each distinct row's LMI once either way, so
both give the same design.  That reduction holds for the synthesis conditions; the exact
mean-square test couples the rows, so check a design with it at :meth:`vertices` (all of
them) and at interior points (:meth:`GeneratorBox.sample`).

References
----------
A. Albert (1962), Estimating the infinitesimal generator of a continuous time, finite state
Markov process, *Ann. Math. Statist.* 33(2), 727-753.
M. Bladt and M. Sørensen (2005), Statistical inference for discretely observed Markov jump
processes, *J. R. Statist. Soc. B* 67(3), 395-410.
S. Boyd, L. El Ghaoui, E. Feron and V. Balakrishnan (1994), *Linear Matrix Inequalities in
System and Control Theory*, SIAM.
F. Garwood (1936), Fiducial limits for the Poisson distribution, *Biometrika* 28, 437-442.
P. Guttorp (1995), *Stochastic Modeling of Scientific Data*, Chapman & Hall.
C. Van Loan (1978), Computing integrals involving the matrix exponential, *IEEE Trans.
Automat. Control* 23(3), 395-404.
"""

from __future__ import annotations

# The tuning constants are importable from here as before the split into modules.
from .box import MAX_VERTICES as MAX_VERTICES
from .box import GeneratorBox, generator_box
from .generator import HESSIAN_STEP as HESSIAN_STEP
from .generator import INFORMATION_RCOND as INFORMATION_RCOND
from .generator import MEMORY_ALPHA as MEMORY_ALPHA
from .generator import RATE_CEILING as RATE_CEILING
from .generator import RATE_FLOOR as RATE_FLOOR
from .generator import GeneratorFit, fit_generator
from .load import load_log
from .log import MAX_EVENTS as MAX_EVENTS
from .log import SAMPLE_RTOL as SAMPLE_RTOL
from .log import PerceptionLog, simulate_jumps
from .noise import NoiseFit, fit_noise

__all__ = [
    "GeneratorBox",
    "GeneratorFit",
    "NoiseFit",
    "PerceptionLog",
    "fit_generator",
    "fit_noise",
    "generator_box",
    "load_log",
    "simulate_jumps",
]
