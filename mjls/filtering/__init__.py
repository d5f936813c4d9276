r"""Robust filters indexed by what the estimator sees of the mode: H-infinity and H2 designs.

The plant and the filter
------------------------
The plant (continuous time; discrete time alike with :math:`x_{k+1}`) is

.. math::

    \dot x = A_i x + E_i w, \qquad y = C_i x + D_i w, \qquad z = L_i x + F_i w,
    \qquad i = r(t),

with ``E_i`` the plant's ``disturbance`` stack, ``D_i`` the ``measurement_feedthrough``
and ``L_i``, ``F_i`` the signal to estimate.  The full-order filter

.. math::

    \dot x_f = A_{f,l} x_f + B_{f,l} y, \qquad \hat z = C_{f,l} x_f + D_{f,l} y

is indexed by the output :math:`l` of a :class:`~mjls.Detector` (``detector=None``: the
mode itself; :meth:`Detector.mode_independent`: one filter).  On the joint chain of
:math:`a = (i, l)` (:meth:`Detector.joint`) the error :math:`e = z - \hat z` is the output
of an ordinary MJLS with state :math:`(x, x_f)`,

.. math::

    \mathcal A_a = \begin{bmatrix} A_i & 0 \\ B_{f,l} C_i & A_{f,l} \end{bmatrix},\quad
    \mathcal B_a = \begin{bmatrix} E_i \\ B_{f,l} D_i \end{bmatrix},\quad
    \mathcal C_a = \begin{bmatrix} L_i - D_{f,l} C_i & -C_{f,l} \end{bmatrix},\quad
    \mathcal D_a = F_i - D_{f,l} D_i ,

so :func:`mjls.hinf_norm` and :func:`mjls.h2_norm` certify any filter independently of
how it was designed (:attr:`FilterDesign.error_loop`).  The plant's state is part of the
loop: the plant must be mean-square stable.

The LMIs (continuous time)
--------------------------
The bounded real lemma on the joint chain (de Souza and Fragoso 1993; Costa, Fragoso and
Todorov 2013, ch. 7) asks for :math:`P_a > 0` with

.. math::

    \begin{bmatrix} \mathcal A_a^T P_a + P_a \mathcal A_a + \sum_b g_{ab} P_b &
        P_a \mathcal B_a & \mathcal C_a^T \\ \cdot & -\gamma^2 I & \mathcal D_a^T \\
        \cdot & \cdot & -I \end{bmatrix} < 0 .

With :math:`P_a = \left[\begin{smallmatrix} X_a & Z_l \\ Z_l & Z_l\end{smallmatrix}\right]`
(:math:`P_a > 0 \iff X_a > Z_l > 0`) and :math:`\hat A_l = Z_l A_{f,l}`,
:math:`\hat B_l = Z_l B_{f,l}`,

.. math::

    P_a \mathcal A_a = \begin{bmatrix} X_a A_i + \hat B_l C_i & \hat A_l \\
        Z_l A_i + \hat B_l C_i & \hat A_l \end{bmatrix}, \qquad
    P_a \mathcal B_a = \begin{bmatrix} X_a E_i + \hat B_l D_i \\
        Z_l E_i + \hat B_l D_i \end{bmatrix},

and every block is affine in :math:`(X_a, Z_l, \hat A_l, \hat B_l, C_{f,l}, D_{f,l},
\gamma^2)`; the filter is :math:`A_{f,l} = Z_l^{-1} \hat A_l`,
:math:`B_{f,l} = Z_l^{-1} \hat B_l`.  With one mode the structure loses nothing (a change
of the filter's coordinates brings any :math:`P` with invertible off-diagonal block to
it, as in Geromel's LTI filtering LMIs).  The variables of the filter side are shared by
the joint states with the same output: sufficient, not necessary.  H2: minimise
:math:`\sum_a \pi_a \operatorname{tr} W_a` under
:math:`\left[\begin{smallmatrix} W_a & \mathcal B_a^T P_a \\ \cdot & P_a
\end{smallmatrix}\right] > 0`, the Lyapunov block with :math:`\mathcal C_a^T \mathcal C_a`
by Schur complement, and :math:`\mathcal D_a = 0` (else the norm is infinite); with the
mode observed the optimum is the stationary Markov-jump Kalman filter of
:func:`markov_kalman_filter` (its observer has
:math:`P = \left[\begin{smallmatrix} Y & Y \\ Y & Y\end{smallmatrix}\right]` in the
coordinates :math:`(x, -\hat x)`, which the structure contains).

The LMIs (discrete time)
------------------------
With :math:`\mathcal E_a(P) = \sum_b p_{ab} P_b` the bounded real lemma is
:math:`[\mathcal A\ \mathcal B]^T \mathcal E_a(P) [\mathcal A\ \mathcal B] +
[\mathcal C\ \mathcal D]^T [\mathcal C\ \mathcal D] < \operatorname{diag}(P_a,
\gamma^2 I)`.  It is dilated with a matrix :math:`G_a` (de Oliveira, Bernussou and Geromel
1999): since :math:`G_a + G_a^T - \mathcal E_a \le G_a \mathcal E_a^{-1} G_a^T`,

.. math::

    \begin{bmatrix} P_a & 0 & (G_a \mathcal A_a)^T & \mathcal C_a^T \\
        \cdot & \gamma^2 I & (G_a \mathcal B_a)^T & \mathcal D_a^T \\
        \cdot & \cdot & G_a + G_a^T - \mathcal E_a(P) & 0 \\
        \cdot & \cdot & \cdot & I \end{bmatrix} > 0

implies it, with :math:`P_a` free and
:math:`G_a = \left[\begin{smallmatrix} G_{1,a} & G_{3,l} \\ G_{2,a} & G_{3,l}
\end{smallmatrix}\right]`, :math:`\hat A_l = G_{3,l} A_{f,l}`,
:math:`\hat B_l = G_{3,l} B_{f,l}`.  H2 is the same dilation of
:math:`P_a > \mathcal A_a^T \mathcal E_a(P) \mathcal A_a + \mathcal C_a^T \mathcal C_a`
and :math:`W_a > \mathcal B_a^T \mathcal E_a(P) \mathcal B_a + \mathcal D_a^T \mathcal
D_a`.

Information orders the levels
-----------------------------
Every LMI is affine in the variables of one joint state, the shared filter variables and
the coupling term.  Equal filter variables for every output solve the detector LMIs with
the mode-independent level (summed over the outputs, the joint chain moves the mode as the
mode chain does), so a detector never does worse than no detector.  For a confusion-matrix
detector (:meth:`Detector.confusion`) averaging the LMIs of the joint states
:math:`(i, l)` with weights :math:`\Psi_{il}` gives the mode-observed LMIs, so the
mode-observed level is never worse; with every row of :math:`\Psi` equal the same average
gives the mode-independent LMIs, so an uninformative detector does exactly as well as none.

How a design is certified
-------------------------
The level is minimised; then at the level times :math:`\sqrt{1 + \eta}` (``backoff``) a
centred point (largest margin) is taken, the filter recovered and its error loop analysed:
exact mean-square stability, then :func:`mjls.hinf_norm` (H-infinity, with the
feedthrough) or the exact H2 norm; the norm must be at most the level times ``1 + rtol``.
Near the optimum the filter gains often grow without bound; the backoff is raised tenfold
(up to 0.1) until the certification passes.  Only full-order filters are designed.
"""

from ._problem import FilterMatrices
from .design import FILTER_BACKOFF, FILTER_RTOL, h2_filter, hinf_filter
from .estimator import FilterFeedback, MarkovFilter
from .result import FilterDesign
from .riccati import markov_kalman_filter

__all__ = [
    "FILTER_BACKOFF",
    "FILTER_RTOL",
    "FilterDesign",
    "FilterFeedback",
    "FilterMatrices",
    "MarkovFilter",
    "h2_filter",
    "hinf_filter",
    "markov_kalman_filter",
]
