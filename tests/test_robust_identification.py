"""Hostile inputs to the perception-log reader, the estimators and the sampled model.

Each test asserts "right to a stated tolerance, or a clear ValueError": memoryless sampled
logs, mode indices that would allocate per mode, numbers that Python's ``float`` accepts
but a CSV of numbers should not, badly encoded or malformed files, stiff modes in the Van
Loan integrals, and text or complex values where numbers or flags are expected.
"""

from __future__ import annotations

import csv
import io
import tracemalloc

import numpy as np
import pytest
import scipy.linalg
import scipy.stats
from hypothesis import assume, given
from hypothesis import strategies as st

import mjls
from mjls._chain import sample_on_grid, sample_path

FORGETS = r"forgets its mode"


def write_csv(tmp_path, rows, name="log.csv"):
    buffer = io.StringIO()
    csv.writer(buffer).writerows(rows)
    path = tmp_path / name
    path.write_bytes(buffer.getvalue().encode("utf-8"))
    return path


# -- memoryless sampled logs ---------------------------------------------------------------


def iid_log(seed: int, N: int, T: int) -> mjls.PerceptionLog:
    rng = np.random.default_rng(seed)
    pi = rng.dirichlet(np.full(N, 3.0))
    modes = rng.choice(N, size=T, p=pi)
    return mjls.PerceptionLog(np.arange(T) * 0.1, modes, mode_names=[str(i) for i in range(N)])


@pytest.mark.slow
def test_memoryless_log_regression():
    # Seed 2 gave an empirical transition matrix with a positive second eigenvalue 0.02:
    # its matrix logarithm is a generator, and the old ceiling test accepted it with a
    # 13 % standard error although the modes are independent draws.
    for seed in range(40):
        log = iid_log(seed, 2, 1000)
        with pytest.raises(ValueError, match=FORGETS):
            mjls.fit_generator(log)


@pytest.mark.slow
@given(seed=st.integers(0, 2**32 - 1), N=st.integers(2, 3),
       T=st.sampled_from([60, 300, 3000]))
def test_memoryless_logs_are_refused(seed, N, T):
    log = iid_log(seed, N, T)
    # a mode never left is refused for that reason instead (a counted rejection)
    assume(np.all(np.bincount(log.mode[:-1], minlength=N) > 0))
    with pytest.raises(ValueError, match=FORGETS):
        mjls.fit_generator(log)
    with pytest.raises(ValueError, match=FORGETS):
        mjls.fit_generator(log, simultaneous=True, confidence=0.99)


@pytest.mark.slow
@given(seed=st.integers(0, 2**32 - 1), scale=st.floats(0.5, 2.0))
def test_logs_with_memory_are_fitted(seed, scale):
    # Rates times h of 0.1-0.3 and 4000 samples: memory is evident (likelihood ratio in the
    # hundreds), so the test must not refuse, and the interval covers the truth often.
    Q = scale * np.array([[-2.0, 2.0], [1.0, -1.0]])
    rng = np.random.default_rng(seed)
    t = np.arange(4000) * 0.1
    modes = sample_on_grid(Q, t, 0, 1, rng)[0]
    fit = mjls.fit_generator(mjls.PerceptionLog(t, modes), simultaneous=True,
                             confidence=0.999)
    assert np.all(fit.lower[[0, 1], [1, 0]] <= Q[[0, 1], [1, 0]])
    assert np.all(Q[[0, 1], [1, 0]] <= fit.upper[[0, 1], [1, 0]])


def test_memory_statistic_is_the_independence_likelihood_ratio():
    # Independent reference: the G statistic of the contingency table of consecutive pairs
    # (scipy) equals the statistic of the unrestricted Markov chain; the generator fit of an
    # embeddable empirical matrix attains the same maximum.
    from mjls.identification.generator import _sampled_counts, memory_statistic

    rng = np.random.default_rng(5)
    t = np.arange(5000) * 0.1
    modes = sample_on_grid(np.array([[-1.0, 1.0], [2.0, -2.0]]), t, 0, 1, rng)[0]
    counts = _sampled_counts(modes, 2)
    fit = mjls.fit_generator(mjls.PerceptionLog(t, modes))
    g, _, dof, _ = scipy.stats.chi2_contingency(counts, correction=False,
                                                lambda_="log-likelihood")
    assert dof == 1
    assert memory_statistic(counts, fit.loglik) == pytest.approx(g, rel=1e-8)


# -- the two samplers that the bootstrap and the event logs use ----------------------------


def test_sample_on_grid_moves_by_the_matrix_exponential():
    Q = np.array([[-3.0, 2.0, 1.0], [0.5, -1.0, 0.5], [1.0, 1.0, -2.0]])
    h = 0.2
    modes = sample_on_grid(Q, np.arange(2001) * h, 0, 20, np.random.default_rng(0))
    counts = np.zeros((3, 3))
    np.add.at(counts, (modes[:, :-1].ravel(), modes[:, 1:].ravel()), 1)
    P = scipy.linalg.expm(Q * h)
    for i in range(3):  # one chi-square test per row, family-wise 1e-3
        _, p = scipy.stats.chisquare(counts[i], counts[i].sum() * P[i])
        assert p > 1e-3 / 3
    again = sample_on_grid(Q, np.arange(2001) * h, 0, 20, np.random.default_rng(0))
    np.testing.assert_array_equal(modes, again)


def test_sample_path_holds_exponential_times_and_caps_its_jumps():
    Q = np.array([[-4.0, 4.0], [0.5, -0.5]])
    times, modes = sample_path(Q, 0.0, 4000.0, np.array([1.0, 0.0]),
                               np.random.default_rng(1))
    held = np.diff(times)
    for i, rate in enumerate((4.0, 0.5)):
        x = held[modes[:-1] == i]
        # mean of n exponentials: standard error rate^-1 / sqrt(n); 4 sigma
        assert abs(x.mean() * rate - 1) < 4 / np.sqrt(x.size)
    assert np.all(modes[1:] != modes[:-1])
    with pytest.raises(ValueError, match="jumps more than 100 times"):
        sample_path(Q, 0.0, 4000.0, np.array([1.0, 0.0]), np.random.default_rng(1),
                    max_jumps=100)


def test_simulate_jumps_refuses_windows_with_too_many_jumps():
    sys = mjls.MarkovJumpSystem(0, 0, 1, [[-1e12, 1e12], [1e12, -1e12]])
    with pytest.raises(ValueError, match=r"about 1e\+15 jumps"):
        mjls.simulate_jumps(sys, 1000.0, rng=0)


# -- mode indices --------------------------------------------------------------------------


def test_huge_mode_index_is_refused_without_allocating(tmp_path):
    path = write_csv(tmp_path, [["time", "mode"], ["0", "0"], ["0.1", str(10**9)],
                                ["0.2", "1"]])
    tracemalloc.start()
    with pytest.raises(ValueError, match=r"line 3, column 'mode': mode 1000000000 is beyond"):
        mjls.load_log(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 10 * 2**20
    digits = write_csv(tmp_path, [["time", "mode"], ["0", "0"], ["0.1", "9" * 400]], "big.csv")
    with pytest.raises(ValueError, match="is beyond what a log of 2 rows can show"):
        mjls.load_log(digits)


@pytest.mark.parametrize("value", [1e20, 2.0**63, 1e300, np.uint64(2**64 - 1)])
def test_huge_array_mode_is_reported_as_given(value):
    with pytest.raises(ValueError, match="is beyond what a log of 2 rows") as info:
        mjls.PerceptionLog([0.0, 1.0], np.array([0, value]))
    assert "-9223372036854775808" not in str(info.value)
    with pytest.raises(ValueError, match="mode must be below the number of modes 2"):
        mjls.PerceptionLog([0.0, 1.0], np.array([0, value]), mode_names=["a", "b"])


def test_mode_of_1e20_is_printed_as_1e20():
    with pytest.raises(ValueError, match=r"mode 1e\+20 at index 1"):
        mjls.PerceptionLog([0.0, 1.0], [0.0, 1e20])


@pytest.mark.parametrize(
    "mode", [["0", "1"], [0, 1 + 0j], "01", [0, None]])
def test_mode_arrays_must_be_real_integers(mode):
    with pytest.raises(ValueError, match="mode must"):
        mjls.PerceptionLog([0.0, 1.0], mode)


@pytest.mark.parametrize("time", [["0", "1"], [0, 1j], "01"])
def test_time_must_be_real_numbers(time):
    with pytest.raises(ValueError, match="time must"):
        mjls.PerceptionLog(time, [0, 1])


# -- the number grammar and the file format ------------------------------------------------


@pytest.mark.parametrize(
    ("cell", "message"),
    [("1_0", "'1_0' is not a number"),
     ("\u0663", "is not a number"),              # Arabic-Indic three
     ("\uff11", "is not a number"),              # fullwidth one
     ("\u00a01.0", "is not a number"),           # no-break space
     ("0x10", "'0x10' is not a number"),
     ("nan", r"nan is not allowed \(NaN or infinite\)"),
     ("-Infinity", "is not allowed"),
     ("1e999", "overflows a float"),
     ("1.0.0", "is not a number")],
)
def test_numbers_follow_a_strict_grammar(tmp_path, cell, message):
    path = write_csv(tmp_path, [["time", "mode", "d"], ["0", "0", "1"], ["0.1", "1", cell]])
    with pytest.raises(ValueError, match=r"log.csv, line 3, column 'd': .*" + message):
        mjls.load_log(path, measurement=["d"])


@pytest.mark.parametrize("cell", ["\u0661", "\u00b2", "+1", "1.0", " 1e0"])
def test_mode_cells_are_ascii_integers(tmp_path, cell):
    path = write_csv(tmp_path, [["time", "mode"], ["0", "0"], ["0.1", cell]])
    with pytest.raises(ValueError, match=r"line 3, column 'mode': mode label .* is not a non-"):
        mjls.load_log(path)


def test_plain_decimals_are_read_exactly(tmp_path):
    cells = ["-1.5", ".5", "2e-3", "+7", "1E+2", "3.", "0"]
    rows = [["time", "mode", "d"]] + [[str(k), str(k % 2), c] for k, c in enumerate(cells)]
    log = mjls.load_log(write_csv(tmp_path, rows), measurement=["d"])
    assert log.measurement[0].tolist() == [float(c) for c in cells]


def test_byte_order_mark_is_allowed(tmp_path):
    path = tmp_path / "bom.csv"
    path.write_bytes("time,mode\n0,0\n0.1,1\n".encode("utf-8-sig"))
    assert mjls.load_log(path).mode.tolist() == [0, 1]


def test_other_encodings_name_the_file_and_line(tmp_path):
    path = tmp_path / "latin.csv"
    path.write_bytes("time,mode,note\n0,0,1\n0.1,1,2\n0.2,1,caf\u00e9\n".encode("latin-1"))
    with pytest.raises(ValueError, match=r"latin.csv, line 4: the file is not UTF-8 text"):
        mjls.load_log(path)


def test_oversized_field_names_the_file_and_line(tmp_path):
    path = tmp_path / "big.csv"
    path.write_text("time,mode,d\n0,0,1\n0.1,1,\"" + "9" * (csv.field_size_limit() + 1) + "\"\n")
    with pytest.raises(ValueError, match=r"big.csv, line 3: malformed CSV: field larger"):
        mjls.load_log(path, measurement=["d"])


def test_malformed_quoting_names_the_file_and_line(tmp_path):
    path = tmp_path / "quote.csv"
    path.write_text('time,mode\n0,0\n0.1,"1"x\n')
    with pytest.raises(ValueError, match=r"quote.csv, line 3: malformed CSV"):
        mjls.load_log(path)


def test_quoted_line_breaks_keep_the_line_numbers(tmp_path):
    path = tmp_path / "notes.csv"
    path.write_text('time,mode,note\n0,0,"two\nlines"\n0.1,1,x\n0.2,1,x\n0.1,0,x\n')
    with pytest.raises(ValueError, match=r"line 6 \(t = 0.1\) does not come after line 5"):
        mjls.load_log(path)
    path.write_text('time,mode,d,note\n0,0,1,"two\nlines"\n0.1,1,oops,x\n')
    with pytest.raises(ValueError, match=r"line 4, column 'd': 'oops' is not a number"):
        mjls.load_log(path, measurement=["d"])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"measurement": "d"}, "measurement must be a sequence of column names"),
     ({"delimiter": ";;"}, "delimiter must be one character"),
     ({"delimiter": '"'}, "delimiter must be one character"),
     ({"time": 3}, "time must be a column name"),
     ({"mode_names": []}, "mode_names must name at least one mode")],
)
def test_load_log_arguments(tmp_path, kwargs, message):
    path = write_csv(tmp_path, [["time", "mode", "d"], ["0", "0", "1"], ["0.1", "1", "2"]])
    with pytest.raises(ValueError, match=message):
        mjls.load_log(path, **kwargs)


HOSTILE = st.text(st.sampled_from(list("0123456789+-.eE_ xinfa\u0663\uff11\u00b2,\"\n\t")),
                  min_size=0, max_size=8)


def strict_number(text: str) -> float | None:
    """Independent reference: ASCII number characters only, then Python's float."""
    body = text.strip(" \t")
    if not body or any(c not in "0123456789+-.eE" for c in body):
        return None
    try:
        value = float(body)
    except ValueError:
        return None
    return value if np.isfinite(value) else None


@given(cells=st.lists(HOSTILE, min_size=2, max_size=5))
def test_hostile_cells_load_exactly_or_raise_value_error(tmp_path_factory, cells):
    rows = [["time", "mode", "d"]] + [[str(k), str(k % 2), c] for k, c in enumerate(cells)]
    path = write_csv(tmp_path_factory.mktemp("h"), rows)
    expected = [strict_number(c) for c in cells]
    try:
        log = mjls.load_log(path, measurement=["d"])
    except ValueError as exc:
        assert "log.csv" in str(exc)
        assert any(v is None for v in expected)
        return
    assert log.measurement[0].tolist() == expected


@given(data=st.binary(min_size=0, max_size=200))
def test_arbitrary_bytes_load_or_raise_value_error(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("b") / "raw.csv"
    path.write_bytes(b"time,mode\n" + data)
    try:
        log = mjls.load_log(path)
    except ValueError as exc:
        assert "raw.csv" in str(exc)
        return
    assert isinstance(log, mjls.PerceptionLog) and len(log) >= 2


# -- stiff modes in the sampled model -------------------------------------------------------


def one_state(a: float, h: float) -> mjls.MarkovJumpSystem:
    return mjls.discretize(mjls.MarkovJumpSystem(a, 1.0, 1.0, [[0.0]], process_noise=1.0), h)


def test_stiff_mode_regression():
    d = one_state(-1e4, 0.1)
    W = d.process_noise[0] @ d.process_noise[0].T
    assert W[0, 0] == pytest.approx(1 / 2e4, rel=1e-12)
    assert d.B[0][0, 0] == pytest.approx(1e-4, rel=1e-12)


@given(log_rate=st.floats(-6, 12), h=st.floats(1e-3, 10.0), sign=st.sampled_from([-1, 1]))
def test_one_state_matches_the_closed_form(log_rate, h, sign):
    a = sign * 10.0**log_rate
    if a * h > 700:  # e^(a h) is beyond the float range: a clear error, not a wrong model
        with pytest.raises(ValueError, match="overflows: e\\^\\(A_0 h\\) exceeds"):
            one_state(a, h)
        return
    d = one_state(a, h)
    W = (d.process_noise[0] @ d.process_noise[0].T)[0, 0]
    assert W == pytest.approx(-np.expm1(2 * a * h) / (-2 * a), rel=1e-10)
    assert d.B[0][0, 0] == pytest.approx(np.expm1(a * h) / a, rel=1e-10)
    assert d.A[0][0, 0] == pytest.approx(np.exp(a * h), rel=1e-10, abs=1e-300)


@given(fast=st.floats(0, 12), slow=st.floats(-6, 0), coupling=st.floats(-3, 3),
       h=st.floats(1e-3, 1.0))
def test_stiff_two_states_match_the_eigen_formula(fast, slow, coupling, h):
    # Independent formula for A = V diag(lam) V^-1:
    # Qd = V [(e^{(lam_i + lam_j) h} - 1) / (lam_i + lam_j) * (V^-1 G G^T V^-T)_ij] V^T.
    # A is upper triangular, so its eigenvalues are its (exactly stored) diagonal and the
    # reference is exact for the stored matrix; the coupling makes it non-normal.
    lam = -np.array([10.0**fast, 10.0**slow])
    assume(lam[0] != lam[1])         # the eigen formula needs distinct eigenvalues
    b = coupling * (lam[1] - lam[0])
    A = np.array([[lam[0], b], [0.0, lam[1]]])
    V = np.array([[1.0, b / (lam[1] - lam[0])], [0.0, 1.0]])
    Vinv = np.array([[1.0, -V[0, 1]], [0.0, 1.0]])
    G = np.array([[1.0, 0.0], [0.3, 2.0]])
    d = mjls.discretize(mjls.MarkovJumpSystem(A, np.ones((2, 1)), np.eye(2), [[0.0]],
                                              process_noise=G), h)
    W = d.process_noise[0] @ d.process_noise[0].T
    M = Vinv @ G @ G.T @ Vinv.T
    total = lam[:, None] + lam[None, :]
    exact = V @ (-np.expm1(total * h) / -total * M) @ V.T
    np.testing.assert_allclose(W, exact, rtol=1e-9, atol=1e-12 * np.abs(exact).max())


def test_unstable_overflow_is_not_blamed_on_the_noise():
    with pytest.raises(ValueError, match="the sampled model of mode 0 overflows") as info:
        one_state(1e4, 0.1)
    assert "process_noise" not in str(info.value)


# -- text, complex and truthy values where numbers or flags are expected --------------------


def two_mode_system():
    return mjls.MarkovJumpSystem(-1.0, 1.0, 1.0, [[-1.0, 1.0], [1.0, -1.0]], noise=1.0,
                                 process_noise=1.0)


@pytest.mark.parametrize("h", ["0.1", b"0.1", True, 0.1 + 0j, np.nan, -0.1])
def test_sample_period_must_be_a_positive_real(h):
    with pytest.raises(ValueError, match="sample_period"):
        mjls.discretize(two_mode_system(), h)


def test_flags_and_levels_refuse_truthy_values():
    log = mjls.PerceptionLog([0, 1, 3, 3.5, 6], [0, 1, 0, 1, 1])
    with pytest.raises(ValueError, match="simultaneous must be True or False"):
        mjls.fit_generator(log, observation="continuous", simultaneous="no")
    with pytest.raises(ValueError, match="confidence must be a real number"):
        mjls.fit_generator(log, observation="continuous", confidence="0.9")
    with pytest.raises(ValueError, match="n_boot must be an integer"):
        mjls.fit_generator(log, observation="continuous", interval="bootstrap", n_boot=True)
    box = mjls.GeneratorBox([[0, 3], [0.4, 0]], [[0, 5], [0.6, 0]])
    with pytest.raises(ValueError, match="by_row must be True or False"):
        box.vertices(by_row="no")
    with pytest.raises(ValueError, match="n must be a positive integer"):
        box.sample(True)
    with pytest.raises(ValueError, match="atol must be a real number"):
        box.contains([[-4, 4], [0.5, -0.5]], atol="1e-9")
    noisy = mjls.PerceptionLog([0.0, 0.1, 0.2, 0.3], [0, 1, 0, 1],
                               measurement=[[0.1, -0.1, 0.3, -0.2]], truth=[[0, 0, 0, 0]])
    with pytest.raises(ValueError, match="diagonal must be True or False"):
        mjls.fit_noise(noisy, [[1.0]], diagonal="no")


def test_kalman_inputs_refuse_complex_and_text():
    bank = mjls.BatchKalmanFilter(mjls.discretize(two_mode_system(), 0.1), 2)
    with pytest.raises(ValueError, match="y must be real"):
        bank.update(np.array([[1.0 + 1j], [0.0]]), np.array([0, 1]))
    with pytest.raises(ValueError, match="u must be a real"):
        bank.predict(np.array([0, 1]), u=[["1"], ["2"]])
    with pytest.raises(ValueError, match="mode must be an integer array"):
        bank.predict(np.array([True, False]))
