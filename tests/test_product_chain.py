"""product_chain: independent chains side by side are the Kronecker sum (product) chain."""

import numpy as np
import pytest

import mjls
from mjls.acc import HIGH_MISDETECTION, LOW_MISDETECTION, acc_system
from mjls.chains import MAX_PRODUCT_MODES

Q3 = np.array([[-3.0, 2.0, 1.0], [0.5, -1.5, 1.0], [2.0, 2.0, -4.0]])
P2 = np.array([[0.9, 0.1], [0.3, 0.7]])
P3 = np.array([[0.5, 0.25, 0.25], [0.0, 0.6, 0.4], [0.2, 0.2, 0.6]])


def _stationary(matrix, dt=0):
    return mjls.MarkovJumpSystem(0.0, 0.0, 0.0, matrix, dt=dt).stationary_distribution()


def test_continuous_time_is_the_kronecker_sum():
    chain = mjls.product_chain(LOW_MISDETECTION, Q3)
    expected = np.kron(LOW_MISDETECTION, np.eye(3)) + np.kron(np.eye(2), Q3)
    np.testing.assert_allclose(chain.generator, expected, rtol=0, atol=1e-15)
    assert chain.nmodes == 6 and chain.dt == 0


def test_three_factors_first_slowest():
    chain = mjls.product_chain(LOW_MISDETECTION, HIGH_MISDETECTION, Q3)
    I2, I3 = np.eye(2), np.eye(3)
    expected = (np.kron(np.kron(LOW_MISDETECTION, I2), I3)
                + np.kron(np.kron(I2, HIGH_MISDETECTION), I3)
                + np.kron(np.kron(I2, I2), Q3))
    np.testing.assert_allclose(chain.generator, expected, rtol=0, atol=1e-15)
    # joint mode i = f0 * 6 + f1 * 3 + f2
    i = chain.factors @ np.array([6, 3, 1])
    np.testing.assert_array_equal(i, np.arange(12))
    assert chain.factors.dtype.kind == "i"


def test_discrete_time_is_the_kronecker_product():
    chain = mjls.product_chain(P2, P3, dt=0.1)
    np.testing.assert_allclose(chain.generator, np.kron(P2, P3), rtol=0, atol=1e-15)
    assert chain.dt == 0.1
    np.testing.assert_allclose(chain.generator.sum(axis=1), 1.0)


@pytest.mark.parametrize("dt", [0, 0.1])
def test_stationary_distribution_is_the_product(dt):
    factors = (LOW_MISDETECTION, Q3) if dt == 0 else (P2, P3)
    chain = mjls.product_chain(*factors, dt=dt)
    expected = np.kron(_stationary(factors[0], dt), _stationary(factors[1], dt))
    np.testing.assert_allclose(_stationary(chain.generator, dt), expected, atol=1e-12)


def test_rates_of_the_joint_chain_by_construction():
    # a joint jump changes one factor, at that factor's rate; two at once never happens
    chain = mjls.product_chain(LOW_MISDETECTION, Q3)
    for a, fa in enumerate(chain.factors):
        for b, fb in enumerate(chain.factors):
            changed = np.flatnonzero(fa != fb)
            if a == b:
                continue
            if len(changed) == 2:
                assert chain.generator[a, b] == 0.0
            elif changed[0] == 0:
                assert chain.generator[a, b] == LOW_MISDETECTION[fa[0], fb[0]]
            else:
                assert chain.generator[a, b] == Q3[fa[1], fb[1]]


def test_one_chain_is_that_chain():
    car = acc_system(HIGH_MISDETECTION)
    chain = mjls.product_chain(car)
    np.testing.assert_array_equal(chain.generator, car.generator)
    assert chain.mode_names == car.mode_names
    np.testing.assert_array_equal(chain.factors[:, 0], np.arange(2))


def test_mode_names_from_systems_and_names():
    car = acc_system()
    chain = mjls.product_chain(car, car)
    assert chain.mode_names == ("misdetected|misdetected", "misdetected|detected",
                                "detected|misdetected", "detected|detected")
    named = mjls.product_chain(car, Q3, names=[None, ("x", "y", "z")])
    assert named.mode_names[-1] == "detected|z"
    assert mjls.product_chain(Q3).mode_names == ("0", "1", "2")


def test_result_is_read_only():
    chain = mjls.product_chain(LOW_MISDETECTION, Q3)
    with pytest.raises(ValueError):
        chain.generator[0, 0] = 1.0
    with pytest.raises(ValueError):
        chain.factors[0, 0] = 1


def test_refuses_mixed_time_domains():
    discrete = mjls.MarkovJumpSystem(0.5, 0.0, 0.0, P2, dt=0.1)
    with pytest.raises(ValueError, match="one time domain"):
        mjls.product_chain(acc_system(), discrete)
    with pytest.raises(ValueError, match="one time domain"):
        mjls.product_chain(discrete, P2)          # the array is read as a generator
    assert mjls.product_chain(discrete, P2, dt=0.1).nmodes == 4


def test_validates_each_factor():
    with pytest.raises(ValueError, match=r"chains\[1\].*sum to 0"):
        mjls.product_chain(LOW_MISDETECTION, [[-1.0, 2.0], [1.0, -1.0]])
    with pytest.raises(ValueError, match=r"chains\[0\].*\[0, 1\]"):
        mjls.product_chain([[1.5, -0.5], [0.0, 1.0]], dt=1)
    with pytest.raises(ValueError, match="at least one chain"):
        mjls.product_chain()
    with pytest.raises(ValueError, match="names"):
        mjls.product_chain(Q3, names=[("a", "b")])


def test_size_checked_before_forming():
    big = np.array([[-1.0, 1.0], [1.0, -1.0]])
    k = int(np.log2(MAX_PRODUCT_MODES))
    assert mjls.product_chain(*([big] * k)).nmodes == MAX_PRODUCT_MODES
    # 2^40 modes would need 10^13 GB: the refusal must come before any allocation
    with pytest.raises(ValueError, match="MAX_PRODUCT_MODES"):
        mjls.product_chain(*([big] * 40))
