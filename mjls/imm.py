r"""State and mode estimation when the mode is not observed: the IMM filter bank.

The mode-aware filters of :mod:`mjls.estimation` are told the mode of every sample.  When
the mode flag is missing or wrong, the interacting multiple model (IMM) estimator of
Blom and Bar-Shalom (1988; Bar-Shalom, Li and Kirubarajan 2001, section 11.6) runs one
Kalman filter per mode and weighs them by mode probabilities :math:`\mu_k(i) =
P(r_k = i \mid y_0, \dots, y_k)` computed from the filters' measurement likelihoods.  The
per-mode filters are filterpy ``KalmanFilter`` objects built from a sampled model
(:func:`mjls.discretize`), with the same per-mode matrices the mode-aware filter uses:
:math:`F_i = A_i`, :math:`B = [B_i\;E_i]`, :math:`Q_i = G_i G_i^T`, :math:`H_i = C_i`,
:math:`R_i = D_i D_i^T`.  The mixing and the mode-probability update are computed here,
not by filterpy's ``IMMEstimator``, for two reasons:

* **Log-likelihoods.**  The posterior :math:`\mu(i) \propto \bar c(i)\, e^{\ell_i}` is
  formed from the log-likelihoods :math:`\ell_i` by log-sum-exp.  filterpy exponentiates
  each :math:`\ell_i` and replaces an underflow by the smallest float, so a sample that
  makes every likelihood underflow (a large innovation, a tight prior) returns the prior
  however strongly the modes differ.
* **Modes of probability zero.**  A mode that cannot be reached (an absorbing chain, a
  prior with zeros) has predicted probability :math:`\bar c(j) = 0`; its mixing weights
  :math:`\omega_{ij} = p_{ij}\mu(i)/\bar c(j)` are 0/0 (filterpy divides anyway).  Such a
  mode carries no weight in any estimate, so its filter is mixed with the posterior
  :math:`\mu` instead, which keeps it finite and is never used until the mode becomes
  reachable, when the ordinary weights apply.

**A measurement that no mode explains.**  With innovation :math:`e_i` and its covariance
:math:`S_i` under mode :math:`i`, :math:`e_i^T S_i^{-1} e_i` is chi-square with p degrees of
freedom if mode :math:`i` is right.  When it exceeds the chi-square quantile
:math:`1 - \alpha` (``outlier_probability`` :math:`= \alpha`, default :math:`10^{-6}`) for
*every* mode of positive probability, :meth:`IMMFilter.update` warns with
:class:`MeasurementOutlierWarning`: the mode probabilities are still the exact Bayes
posterior of the model (the relative likelihoods), but the model explains the sample badly
and that posterior should not be trusted.  It is a warning and not an error because a
filter inside a simulation loop must keep running through a rare outlier; turn it into an
error with :func:`warnings.simplefilter` ``("error", mjls.MeasurementOutlierWarning)``.

**The transition-matrix convention.**  ``sys.generator`` is row-stochastic,
:math:`p_{ij} = P(r_{k+1} = j \mid r_k = i)`, so the predicted mode probabilities are
:math:`\bar c = \mu P`; ``tests/test_imm.py`` checks them for an asymmetric :math:`P` (the
mT reading fails it).  (filterpy's ``IMMEstimator`` docstring states the opposite
convention for its ``M`` while its code uses this one.)

**Timing.**  The mode probabilities are mixed through :math:`P` before each prediction and
also once at construction, so the prior ``initial_probabilities`` is the distribution of
the mode *one step before* the first measurement (the default, the stationary
distribution, is the same either way).  The filter of mode :math:`j` predicts with
:math:`F_j`: the mode of the coming period, where :class:`~mjls.ModeKalmanFilter` uses the
mode at its start; the two agree when only the measurement switches (as in the ACC
model).

**A detector's flag** may be fused as a further observation of the mode: with a confusion
matrix :math:`\Psi_{il} = P(\ell \mid i)` (``flag_likelihood``), the update multiplies the
predicted mode probabilities by :math:`\Psi_{i\ell}` before the measurement update.  That
is the exact Bayes step when the flags are independent given the modes (a discrete-time
:meth:`~mjls.Detector.confusion` detector); a perfect flag (:math:`\Psi = I`) reduces the
IMM to the mode-aware Kalman filter.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from scipy.special import logsumexp
from scipy.stats import chi2

from ._validation import as_matrix, as_vector, check_distribution, check_int, check_positive
from .estimation import SampledModel
from .model import MarkovJumpSystem, check_system
from .simulation import Controller

__all__ = ["IMMFilter", "IMMStateFeedback", "MeasurementOutlierWarning"]


class MeasurementOutlierWarning(UserWarning):
    """A measurement that no mode of an :class:`IMMFilter` explains.

    Issued by :meth:`IMMFilter.update` when the squared Mahalanobis distance of the
    innovation exceeds the chi-square quantile ``1 - outlier_probability`` under every mode
    of positive probability (module :mod:`mjls.imm`).

    Examples
    --------
    >>> import warnings, mjls
    >>> issubclass(mjls.MeasurementOutlierWarning, UserWarning)
    True
    """


def _kalman_filter():
    try:
        from filterpy.kalman import KalmanFilter
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("IMMFilter needs filterpy: pip install 'mjls[kalman]'") from exc
    return KalmanFilter


class IMMFilter:
    r"""Interacting multiple model estimator of a sampled MJLS whose mode is not observed.

    At each sample call :meth:`update` with the measurement (and, if a detector is
    modelled, its flag), then :meth:`predict` with the input held over the coming period.

    Parameters
    ----------
    sys : MarkovJumpSystem
        Discrete-time model with at least two modes, for instance from
        :func:`mjls.discretize`; its transition matrix is row-stochastic (module
        docstring).
    initial_state : array_like, shape (n,), optional
        Prior mean (default zero), the same for every mode's filter.
    initial_cov : array_like, shape (n, n), optional
        Prior covariance (default identity); symmetric positive semidefinite.
    initial_probabilities : array_like or int, optional
        Prior mode distribution (default: stationary); see the module docstring on timing.
        Zeros are allowed (a mode not reachable yet).
    flag_likelihood : array_like, shape (N, M), optional
        Confusion matrix ``P(flag = l | mode = i)`` of a detector whose flag is passed to
        :meth:`update`; default: no flag.
    outlier_probability : float, optional
        Level :math:`\alpha` of the outlier test of :meth:`update` (default ``1e-6``): a
        sample whose innovation lies beyond the chi-square quantile :math:`1 - \alpha`
        under every possible mode triggers :class:`MeasurementOutlierWarning`.

    Attributes
    ----------
    filters : list of filterpy.kalman.KalmanFilter
        One Kalman filter per mode.
    log_likelihoods : numpy.ndarray, shape (N,)
        Log-likelihood of the last measurement under each mode (``-inf`` before the first
        update).

    Raises
    ------
    ValueError
        If ``sys`` is not discrete-time with N >= 2 modes, a mode's measurement covariance
        is not positive definite, ``initial_cov`` is not symmetric positive semidefinite,
        or an argument has the wrong shape.
    ImportError
        If filterpy is not installed.

    Examples
    --------
    The ACC model sampled at 20 Hz: one detected-mode sample of the distance close to the
    prediction makes "detected" far more likely than the prior says.

    >>> import numpy as np, mjls
    >>> sys = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]],
    ...                             [np.diag([0, 1]), np.eye(2)], [[-4, 4], [0.5, -0.5]],
    ...                             noise=[np.eye(2), np.diag([0.05, 0.5])],
    ...                             process_noise=[[0], [-1]])
    >>> imm = mjls.IMMFilter(mjls.discretize(sys, 0.05), initial_state=[-5, -4],
    ...                      initial_cov=0.01 * np.eye(2))
    >>> imm.update([-5.0, -4.0])
    >>> imm.mode_probabilities.round(3)
    array([0.002, 0.998])
    """

    def __init__(self, sys: MarkovJumpSystem, initial_state: Any = None,
                 initial_cov: Any = None, initial_probabilities: Any = None,
                 flag_likelihood: Any = None, outlier_probability: float = 1e-6) -> None:
        KalmanFilter = _kalman_filter()
        sys = check_system(sys, "sys", time="discrete")
        N, n, p = sys.nmodes, sys.nstates, sys.noutputs
        if N < 2:
            raise ValueError(f"sys must have at least two modes for an IMM, got {N}")
        x0, P0 = SampledModel(sys).initial(initial_state, initial_cov)
        mu0 = (sys.stationary_distribution() if initial_probabilities is None
               else check_distribution(initial_probabilities, N, "initial_probabilities"))
        alpha = check_positive(outlier_probability, "outlier_probability")
        if alpha >= 1:
            raise ValueError(f"outlier_probability must be in (0, 1), got {alpha!r}")
        arrays = sys.stacked
        self.filters = []
        for i in range(N):
            R = arrays.noise[i] @ arrays.noise[i].T
            if p == 0 or np.linalg.eigvalsh(R)[0] <= 0:
                raise ValueError(
                    f"sys.noise[{i}] must give a positive definite measurement covariance "
                    "D D^T: the IMM weighs the modes by the likelihood of every channel")
            kf = KalmanFilter(dim_x=n, dim_z=p, dim_u=sys.ninputs + sys.ndisturbances)
            kf.x, kf.P = x0.reshape(n, 1).copy(), P0.copy()
            kf.F, kf.H, kf.R = np.array(arrays.A[i]), np.array(arrays.C[i]), R
            kf.B = np.hstack([arrays.B[i], arrays.disturbance[i]])
            kf.Q = arrays.process_noise[i] @ arrays.process_noise[i].T
            self.filters.append(kf)
        self.sys = sys
        self._transition = np.array(sys.generator)
        self._threshold = float(chi2.isf(alpha, p))
        self._mu = mu0
        self.log_likelihoods = np.full(N, -np.inf)
        self._mix()
        if flag_likelihood is None:
            self._flags = None
        else:
            self._flags = as_matrix(flag_likelihood, "flag_likelihood", (N, None))
            if self._flags.min() < 0 or np.any(np.abs(self._flags.sum(axis=1) - 1) > 1e-9):
                raise ValueError("flag_likelihood must have rows of probabilities summing to 1")

    def _mix(self) -> None:
        """Predicted mode probabilities ``mu P`` and the mixing weights of every filter."""
        self._predicted = self._mu @ self._transition
        joint = self._mu[:, None] * self._transition  # joint[i, j] = P(r = i, r' = j)
        reachable = self._predicted > 0
        self._omega = np.where(reachable, joint / np.where(reachable, self._predicted, 1.0),
                               self._mu[:, None])

    def _combined(self) -> tuple[np.ndarray, np.ndarray]:
        xs = np.array([f.x[:, 0] for f in self.filters])
        x = self._mu @ xs
        dev = xs - x
        P = np.einsum("i,ijk->jk", self._mu,
                      np.array([f.P for f in self.filters]) + dev[:, :, None] * dev[:, None, :])
        return x, P

    @property
    def x(self) -> np.ndarray:
        """Current combined estimate, shape (n,)."""
        return self._combined()[0]

    @property
    def P(self) -> np.ndarray:
        """Current combined error covariance (spread of the filters included), (n, n)."""
        return self._combined()[1]

    @property
    def mode_probabilities(self) -> np.ndarray:
        """Current mode probabilities ``mu``, shape (N,)."""
        return self._mu.copy()

    def update(self, y: Any, flag: int | None = None) -> None:
        """Measurement update with the sample ``y`` (shape (p,)) and optionally a flag.

        ``flag`` is a detector output, an integer in ``0..M-1`` (not a bool), and needs
        ``flag_likelihood``.  Warns with :class:`MeasurementOutlierWarning` when no mode
        of positive probability explains ``y`` (module docstring).
        """
        z = as_vector(y, "y", self.sys.noutputs).reshape(-1, 1)
        prior = self._predicted
        if flag is not None:
            if self._flags is None:
                raise ValueError("flag given but no flag_likelihood was set")
            flag = check_int(flag, "flag", 0, self._flags.shape[1] - 1)
            # the predicted mode probabilities times P(flag | mode): the prior of this update
            prior = prior * self._flags[:, flag]
            if prior.sum() <= 0:
                raise ValueError(f"flag {flag} has probability 0 under the predicted modes")
        possible = prior > 0
        for f in self.filters:
            f.update(z)
        self.log_likelihoods = np.array([f.log_likelihood for f in self.filters])
        distances = np.array([f.mahalanobis ** 2 for f in self.filters])
        with np.errstate(divide="ignore"):
            log_post = np.log(prior) + self.log_likelihoods
        self._mu = np.exp(log_post - logsumexp(log_post))
        if np.all(distances[possible] > self._threshold):
            warnings.warn(
                f"y = {z[:, 0].tolist()} is beyond the chi-square quantile "
                f"{self._threshold:.4g} of every possible mode (squared Mahalanobis "
                f"distances {np.round(distances[possible], 4).tolist()}); the mode "
                "probabilities are the relative likelihoods of a sample the model does not "
                "explain", MeasurementOutlierWarning, stacklevel=2)
        self._mix()

    def predict(self, u: Any = None, d: Any = None) -> None:
        """Mix the filters and predict over one period with input ``u`` and known input ``d``."""
        m, l = self.sys.ninputs, self.sys.ndisturbances
        u = np.zeros(m) if u is None else as_vector(u, "u", m)
        d = np.zeros(l) if d is None else as_vector(d, "d", l)
        xs = np.array([f.x[:, 0] for f in self.filters])
        Ps = np.array([f.P for f in self.filters])
        mixed = self._omega.T @ xs  # mixed[j] = sum_i omega[i, j] x_i
        for j, f in enumerate(self.filters):
            dev = xs - mixed[j]
            f.x = mixed[j].reshape(-1, 1).copy()
            f.P = np.einsum("i,ijk->jk", self._omega[:, j],
                            Ps + dev[:, :, None] * dev[:, None, :])
            f.predict(np.concatenate([u, d]).reshape(-1, 1))


class IMMStateFeedback(Controller):
    """Certainty-equivalent feedback ``u = K x_hat`` on the IMM estimate, for simulation.

    The controller ignores the mode flags it is given: it estimates the state and the mode
    from the measurements alone (one :class:`IMMFilter` per path; Python-level loop over
    paths, so it is slower than the static gains).  The known input is taken as zero
    (model it as process noise in ``model``).

    Parameters
    ----------
    model : MarkovJumpSystem
        Continuous-time model the filters use; sampled at ``sample_period`` with
        :func:`mjls.discretize` (``measurement='white'``, as :func:`mjls.simulate`).
    gain : array_like, shape (m, n)
        State-feedback gain, ``u = +K x_hat``.
    sample_period : float
    initial_state, initial_cov : array_like, optional
        The filters' prior (defaults zero and identity).

    Examples
    --------
    >>> import numpy as np, mjls
    >>> model = mjls.MarkovJumpSystem([[0, 1], [0, 0]], [[0], [1]],
    ...                               [np.diag([0, 1]), np.eye(2)], [[-4, 4], [0.5, -0.5]],
    ...                               noise=[np.eye(2), np.diag([0.05, 0.5])],
    ...                               process_noise=[[0], [-1]])
    >>> ctrl = mjls.IMMStateFeedback(model, [[-2.61, -1.76]], 0.05, initial_state=[-5, -4])
    >>> ctrl.reset(1, np.random.default_rng(0))
    >>> ctrl(0.0, np.array([[-5.0, -4.0]]), np.array([1])).round(2)
    array([[20.09]])
    """

    def __init__(self, model: MarkovJumpSystem, gain: Any, sample_period: float, *,
                 initial_state: Any = None, initial_cov: Any = None) -> None:
        from .estimation import discretize

        super().__init__(sample_period)
        model = check_system(model, "model", time="continuous")
        self.model = model
        self.gain = as_matrix(gain, "gain", (model.ninputs, model.nstates))
        self.sampled = discretize(model, self.sample_period)
        self._prior = (initial_state, initial_cov)
        IMMFilter(self.sampled, *self._prior)  # validates
        self.filters: list[IMMFilter] = []

    def check_system(self, sys: MarkovJumpSystem) -> None:
        """The plant must have the model's numbers of states, inputs and outputs."""
        m = self.model
        if (sys.nstates, sys.ninputs, sys.noutputs) != (m.nstates, m.ninputs, m.noutputs):
            raise ValueError("the plant's (n, m, p) must match the IMM model's")

    def reset(self, n_paths: int, rng: np.random.Generator) -> None:
        """One fresh IMM per path, at the prior."""
        self.filters = [IMMFilter(self.sampled, *self._prior) for _ in range(n_paths)]

    def __call__(self, t: float, y: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """Update every path's IMM with ``y``, act on the estimate, predict."""
        u = np.empty((y.shape[0], self.gain.shape[0]))
        for k, f in enumerate(self.filters):
            f.update(y[k])
            u[k] = self.gain @ f.x
            f.predict(u[k])
        return u
