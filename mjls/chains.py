r"""Independent Markov chains run side by side as one chain: :func:`product_chain`.

When k chains jump independently of each other (the perception of k cars, each missing its
predecessor on its own), the pair (or tuple) of their modes is again a Markov chain.  Its
modes are the tuples :math:`(i_1, \dots, i_k)`, ordered lexicographically with the first
factor slowest, so joint mode :math:`i = \sum_r i_r \prod_{s > r} N_s`.

* Continuous time: two independent chains never jump at the same instant, so the joint rate
  from :math:`(i_1, \dots, i_k)` to a tuple that differs in factor r only is the rate of
  factor r; the generator is the Kronecker sum
  :math:`Q = Q_1 \oplus \dots \oplus Q_k = \sum_r I \otimes \dots \otimes Q_r \otimes
  \dots \otimes I`.
* Discrete time: the factors step together, each with its own probabilities; the
  transition matrix is the Kronecker product :math:`P = P_1 \otimes \dots \otimes P_k`.

In both cases the product of the factors' stationary distributions is stationary for the
joint chain (Kronecker sum: :math:`(\pi_1 \otimes \pi_2)(Q_1 \oplus Q_2) = \pi_1 Q_1 \otimes
\pi_2 + \pi_1 \otimes \pi_2 Q_2 = 0`; product: the mixed-product rule), and it is the only
one when every factor is irreducible (and, in discrete time, aperiodic).

The joint chain has :math:`\prod_r N_r` modes, so its matrix grows as the square of a
product; :data:`MAX_PRODUCT_MODES` bounds it and the size is checked before anything is
formed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import reduce
from typing import Any

import numpy as np

from ._linalg import readonly
from ._validation import check_generator, check_labels
from .model import MarkovJumpSystem

__all__ = ["MAX_PRODUCT_MODES", "ProductChain", "product_chain"]

#: Largest number of joint modes :func:`product_chain` forms: 1024 modes make an 8 MiB
#: generator, and every analysis of a system on it works on N coupled n x n matrices.
MAX_PRODUCT_MODES = 1024


@dataclass(frozen=True, eq=False)
class ProductChain:
    """Independent chains as one chain: the result of :func:`product_chain`.

    Attributes
    ----------
    generator : ndarray, shape (N, N)
        Generator (continuous time) or transition matrix (discrete time) of the joint chain,
        read-only.
    factors : ndarray of int, shape (N, k)
        ``factors[i, r]``: the mode of chain r in joint mode i (lexicographic order, first
        factor slowest), read-only.
    mode_names : tuple of str
        ``"a|b|..."``: the factors' mode names joined by ``|``.
    dt : float or True
        0 for continuous time, else the common sample period of the factors.
    sizes : tuple of int
        Number of modes of each factor.

    Examples
    --------
    >>> import mjls
    >>> chain = mjls.product_chain([[-1, 1], [2, -2]], [[-3, 3], [4, -4]],
    ...                            names=[("a", "b"), ("c", "d")])
    >>> chain.nmodes, chain.mode_names
    (4, ('a|c', 'a|d', 'b|c', 'b|d'))
    >>> chain.factors[2]
    array([1, 0])
    """

    generator: np.ndarray
    factors: np.ndarray
    mode_names: tuple[str, ...]
    dt: float | bool
    sizes: tuple[int, ...]

    @property
    def nmodes(self) -> int:
        """Number of joint modes N."""
        return self.generator.shape[0]

    @property
    def nfactors(self) -> int:
        """Number of factor chains k."""
        return len(self.sizes)

    def __repr__(self) -> str:
        domain = "continuous time" if self.dt == 0 else f"dt = {self.dt}"
        sizes = " x ".join(str(s) for s in self.sizes)
        return f"ProductChain({sizes} = {self.nmodes} modes, {domain})"


def _factor(chain: Any, dt: Any) -> tuple[Any, Any, tuple[str, ...] | None]:
    """(matrix, time domain, mode names) of one factor; an array takes the ``dt`` argument."""
    if isinstance(chain, MarkovJumpSystem):
        return chain.generator, chain.dt, chain.mode_names
    return chain, dt, None


def _domain(dt: Any) -> str:
    return "continuous time" if dt is not True and float(dt) == 0 else f"dt = {dt}"


def product_chain(*chains: Any, dt: float | bool = 0, names: Any = None) -> ProductChain:
    r"""Independent Markov chains side by side as one chain (Kronecker sum or product).

    Parameters
    ----------
    *chains : array_like or MarkovJumpSystem
        The factor chains, at least one: generators (continuous time) or transition matrices
        (discrete time), or systems, whose generator, time domain and mode names are used.
    dt : float or True, optional
        Time domain of the factors given as arrays, as in :class:`MarkovJumpSystem`: 0
        (default) for generators, a sample period or True for transition matrices.
    names : sequence of sequences of str, optional
        Mode names of each factor (an entry None keeps the default: a system's mode names,
        else ``'0'``, ``'1'``, ...).

    Returns
    -------
    ProductChain
        ``generator``, ``factors`` (N, k), ``mode_names``, ``dt``, ``nmodes``.

    Raises
    ------
    ValueError
        If no chain is given, if a factor is not a valid generator (transition matrix), if
        the factors live in different time domains, if ``names`` does not fit, or if the
        product would have more than :data:`MAX_PRODUCT_MODES` modes.

    Examples
    --------
    Two perception chains of the ACC study side by side; the joint stationary distribution
    is the product of the factors':

    >>> import numpy as np, mjls
    >>> from mjls.acc import acc_system
    >>> car = acc_system()
    >>> chain = mjls.product_chain(car, car)
    >>> chain.mode_names[1]
    'misdetected|detected'
    >>> chain.generator[1]
    array([ 0.5, -4.5,  0. ,  4. ])
    >>> pi = car.stationary_distribution()
    >>> sys2 = mjls.MarkovJumpSystem(0.0, 0.0, 0.0, chain.generator)
    >>> bool(np.allclose(sys2.stationary_distribution(), np.kron(pi, pi)))
    True

    Discrete time: the Kronecker product of the transition matrices.

    >>> mjls.product_chain([[0.9, 0.1], [0.2, 0.8]], [[1.0]], dt=0.1).generator
    array([[0.9, 0.1],
           [0.2, 0.8]])
    """
    if not chains:
        raise ValueError("product_chain needs at least one chain, got none")
    raw = [_factor(chain, dt) for chain in chains]
    if len({_domain(d) for _, d, _ in raw}) > 1:
        listed = ", ".join(f"chains[{r}]: {_domain(d)}" for r, (_, d, _) in enumerate(raw))
        raise ValueError(f"the chains must share one time domain, got {listed}")
    common = raw[0][1]
    discrete = _domain(common) != "continuous time"
    matrices = [check_generator(m, f"chains[{r}]", discrete=discrete)
                for r, (m, _, _) in enumerate(raw)]
    sizes = tuple(m.shape[0] for m in matrices)
    total = math.prod(sizes)
    if total > MAX_PRODUCT_MODES:
        raise ValueError(
            f"the product of chains with {' x '.join(map(str, sizes))} modes has {total} "
            f"modes, more than MAX_PRODUCT_MODES = {MAX_PRODUCT_MODES}")
    labels = _names(names, raw, sizes)
    if discrete:
        joint = reduce(np.kron, matrices)
    else:
        joint = sum(np.kron(np.kron(np.eye(math.prod(sizes[:r])), m),
                            np.eye(math.prod(sizes[r + 1:])))
                    for r, m in enumerate(matrices))
    factors = np.indices(sizes).reshape(len(sizes), -1).T.copy()
    factors.setflags(write=False)
    mode_names = tuple("|".join(labels[r][f] for r, f in enumerate(row)) for row in factors)
    return ProductChain(readonly(joint), factors, mode_names, common, sizes)


def _names(names: Any, raw: list, sizes: tuple[int, ...]) -> list[tuple[str, ...]]:
    k = len(sizes)
    if names is None:
        names = [None] * k
    elif isinstance(names, str) or len(names) != k:
        raise ValueError(f"names must be a sequence of {k} name sequences (or None), "
                         f"got {names!r}")
    out = []
    for r, (given, (_, _, own)) in enumerate(zip(names, raw, strict=True)):
        if given is None:
            given = own if own is not None else tuple(str(i) for i in range(sizes[r]))
        out.append(check_labels(given, sizes[r], f"names[{r}]", ""))
    return out
