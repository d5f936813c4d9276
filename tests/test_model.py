"""The MarkovJumpSystem model: construction, views, feedback and input validation."""

import subprocess
import sys as pysys

import control
import numpy as np
import pytest

import mjls

ACC_Q_LOW = [[-4.0, 4.0], [0.5, -0.5]]


def acc_system(**kw):
    return mjls.MarkovJumpSystem(
        [[0, 1], [0, 0]], [[0], [1]], [np.diag([0, 1]), np.eye(2)], ACC_Q_LOW,
        noise=[np.diag([1, 1]), np.diag([0.05, 0.5])], disturbance=[[0], [-1]], **kw)


class TestConstruction:
    def test_shared_and_per_mode_matrices(self):
        sys = acc_system()
        assert (sys.nmodes, sys.nstates, sys.ninputs, sys.noutputs, sys.ndisturbances) == (
            2, 2, 1, 2, 1)
        np.testing.assert_array_equal(sys.A[0], sys.A[1])
        np.testing.assert_array_equal(sys.C[0], np.diag([0.0, 1.0]))
        np.testing.assert_array_equal(sys.noise[1], np.diag([0.05, 0.5]))
        assert sys.process_noise[0].shape == (2, 0)

    def test_three_dimensional_array_is_per_mode(self):
        A = np.stack([-np.eye(2), -2 * np.eye(2)])
        sys = mjls.MarkovJumpSystem(A, np.ones((2, 1)), np.eye(2), ACC_Q_LOW)
        np.testing.assert_array_equal(sys.A[1], -2 * np.eye(2))

    def test_matrices_are_read_only(self):
        sys = acc_system()
        with pytest.raises(ValueError, match="read-only"):
            sys.A[0][0, 0] = 1.0
        with pytest.raises(ValueError, match="read-only"):
            sys.generator[0, 0] = 1.0

    def test_inputs_are_copied(self):
        A = np.array([[-1.0]])
        sys = mjls.MarkovJumpSystem(A, [[1.0]], [[1.0]], [[0.0]])
        A[0, 0] = 5.0
        assert sys.A[0][0, 0] == -1.0

    def test_default_signal_names_follow_python_control(self):
        sys = acc_system()
        assert sys.state_labels == ("x[0]", "x[1]")
        assert sys.input_labels == ("u[0]",)
        assert sys.output_labels == ("y[0]", "y[1]")
        assert sys.disturbance_labels == ("d[0]",)
        assert sys.mode_names == ("0", "1")

    def test_continuous_and_discrete_time(self):
        assert acc_system().isctime()
        dsys = mjls.MarkovJumpSystem(0.5, 1, 1, [[0.9, 0.1], [0.2, 0.8]], dt=0.1)
        assert dsys.isdtime() and dsys.dt == 0.1
        assert mjls.MarkovJumpSystem(0.5, 1, 1, [[1.0]], dt=True).dt is True


class TestModeChain:
    def test_acc_stationary_distribution(self):
        np.testing.assert_allclose(acc_system().stationary_distribution(), [1 / 9, 8 / 9],
                                   rtol=1e-12)

    def test_stationary_distribution_solves_pi_q(self):
        rng = np.random.default_rng(3)
        Q = rng.random((4, 4))
        np.fill_diagonal(Q, 0)
        np.fill_diagonal(Q, -Q.sum(axis=1))
        pi = mjls.MarkovJumpSystem(-1, 1, 1, Q).stationary_distribution()
        np.testing.assert_allclose(pi @ Q, 0, atol=1e-13)
        assert pi.sum() == pytest.approx(1.0) and np.all(pi >= 0)

    def test_discrete_stationary_distribution(self):
        P = np.array([[0.9, 0.1], [0.3, 0.7]])
        pi = mjls.MarkovJumpSystem(0.5, 1, 1, P, dt=1).stationary_distribution()
        np.testing.assert_allclose(pi @ P, pi, atol=1e-14)
        np.testing.assert_allclose(pi, [0.75, 0.25])

    def test_reducible_chain_has_no_unique_distribution(self):
        sys = mjls.MarkovJumpSystem(-1, 1, 1, np.zeros((2, 2)))
        with pytest.raises(ValueError, match="not unique"):
            sys.stationary_distribution()

    def test_with_generator(self):
        sys = acc_system()
        high = sys.with_generator([[-4, 4], [3, -3]])
        np.testing.assert_array_equal(high.generator, [[-4, 4], [3, -3]])
        np.testing.assert_array_equal(sys.generator, ACC_Q_LOW)
        with pytest.raises(ValueError, match=r"generator must have shape \(2, 2\)"):
            sys.with_generator([[0.0]])


class TestViews:
    def test_mode_is_python_control_statespace(self):
        sys = acc_system(states=["gap", "dv"], outputs=["y_gap", "y_dv"], inputs=["accel"],
                         mode_names=["miss", "hit"], name="acc")
        m0 = sys.mode(0)
        assert isinstance(m0, control.StateSpace)
        np.testing.assert_array_equal(m0.C, np.diag([0.0, 1.0]))
        np.testing.assert_array_equal(m0.D, np.zeros((2, 1)))
        assert m0.state_labels == ["gap", "dv"] and m0.input_labels == ["accel"]
        assert m0.name == "acc[miss]"
        assert sys.mode(1).isctime()

    def test_mode_index_checked(self):
        with pytest.raises(ValueError, match=r"i must be an integer in 0\.\.1, got 2"):
            acc_system().mode(2)

    def test_repr_and_notebook_views(self):
        sys = acc_system(mode_names=["misdetected", "detected"], name="acc")
        text = repr(sys)
        assert "continuous-time, 2 modes, 2 states, 1 input, 2 outputs" in text
        assert "misdetected" in text and "noise" in text
        assert "<table" in sys._repr_html_() and "misdetected" in sys._repr_html_()
        latex = sys._repr_latex_()
        assert latex.startswith("$$") and r"\begin{bmatrix}" in latex and "D_{1}" in latex


class TestFeedback:
    def test_closed_loop_matrices(self):
        sys = acc_system()
        K = [np.array([[0.0, -2.52]]), np.array([[-2.61, -1.76]])]
        cl = sys.feedback(K)
        for i in range(2):
            np.testing.assert_allclose(cl.A[i], sys.A[i] + sys.B[i] @ K[i] @ sys.C[i])
            np.testing.assert_allclose(cl.process_noise[i], sys.B[i] @ K[i] @ sys.noise[i])
        np.testing.assert_array_equal(cl.B[0], sys.disturbance[0])
        assert cl.input_labels == sys.disturbance_labels
        assert cl.noise[0].shape == (2, 0)
        np.testing.assert_array_equal(cl.gains[1], K[1])

    def test_one_gain_for_all_modes(self):
        cl = acc_system().feedback([[-1.0, -1.0]])
        np.testing.assert_array_equal(cl.gains[0], cl.gains[1])

    def test_process_noise_is_kept(self):
        sys = mjls.MarkovJumpSystem(-1, 1, 1, [[0.0]], noise=0.5, process_noise=2.0)
        cl = sys.feedback(-3.0)
        np.testing.assert_allclose(cl.process_noise[0], [[-1.5, 2.0]])

    def test_wrong_number_of_gains(self):
        with pytest.raises(ValueError, match="gains must be one matrix or a sequence of 2"):
            acc_system().feedback([np.zeros((1, 2))] * 3)

    def test_wrong_gain_shape(self):
        with pytest.raises(ValueError, match=r"gains\[1\] must have shape \(1, 2\), got shape "
                                             r"\(2, 1\)"):
            acc_system().feedback([np.zeros((1, 2)), np.zeros((2, 1))])


class TestValidation:
    """Every rule gives a ValueError that names the argument and the offending value."""

    def test_negative_off_diagonal_rate(self):
        with pytest.raises(ValueError, match=r"non-negative off-diagonal.*generator\[1, 0\] = -1"):
            mjls.MarkovJumpSystem(-1, 1, 1, [[-1, 1], [-1, 1]])

    def test_rows_must_sum_to_zero(self):
        with pytest.raises(ValueError, match=r"every row of generator must sum to 0.*row 0 "
                                             r"summing to 1"):
            mjls.MarkovJumpSystem(-1, 1, 1, [[0, 1], [1, -1]])

    def test_row_sum_tolerance_is_relative(self):
        mjls.MarkovJumpSystem(-1, 1, 1, [[-1e6, 1e6 + 1e-4], [1, -1]])
        with pytest.raises(ValueError, match="tolerance 1e-09"):
            mjls.MarkovJumpSystem(-1, 1, 1, [[-1e6, 1e6 + 1e-2], [1, -1]])

    def test_generator_must_be_square(self):
        with pytest.raises(ValueError, match=r"generator must be a square N x N matrix.*\(1, 2\)"):
            mjls.MarkovJumpSystem(-1, 1, 1, [[0.0, 0.0]])

    def test_transition_matrix_rules(self):
        with pytest.raises(ValueError,
                           match=r"entries must lie in \[0, 1\].*generator\[1, 0\] = 1\.5"):
            mjls.MarkovJumpSystem(0.5, 1, 1, [[0.5, 0.5], [1.5, -0.5]], dt=1)
        with pytest.raises(ValueError, match="must sum to 1"):
            mjls.MarkovJumpSystem(0.5, 1, 1, [[0.5, 0.4], [0.5, 0.5]], dt=1)

    @pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
    def test_non_finite_entries(self, bad):
        with pytest.raises(ValueError, match="A must have finite entries"):
            mjls.MarkovJumpSystem([[bad]], 1, 1, [[0.0]])
        with pytest.raises(ValueError, match=r"noise\[1\] must have finite entries"):
            mjls.MarkovJumpSystem(-1, 1, 1, ACC_Q_LOW, noise=[[[1.0]], [[bad]]])
        with pytest.raises(ValueError, match="generator must have finite entries"):
            mjls.MarkovJumpSystem(-1, 1, 1, [[bad, 0], [0, 0]])

    def test_inconsistent_shapes(self):
        with pytest.raises(ValueError, match=r"B must have shape \(2, \*\), got shape \(3, 1\)"):
            mjls.MarkovJumpSystem(np.eye(2), np.ones((3, 1)), np.eye(2), [[0.0]])
        with pytest.raises(ValueError, match=r"C must have shape \(\*, 2\), got shape \(1, 3\)"):
            mjls.MarkovJumpSystem(np.eye(2), np.ones((2, 1)), np.ones((1, 3)), [[0.0]])
        with pytest.raises(ValueError, match=r"A must be square"):
            mjls.MarkovJumpSystem(np.ones((2, 3)), np.ones((2, 1)), np.eye(2), [[0.0]])
        with pytest.raises(ValueError, match=r"noise must have shape \(2, \*\)"):
            mjls.MarkovJumpSystem(np.eye(2), np.ones((2, 1)), np.eye(2), [[0.0]],
                                  noise=np.eye(3))
        with pytest.raises(ValueError, match=r"C\[1\] must have the shape of C\[0\]"):
            mjls.MarkovJumpSystem(np.eye(2), np.ones((2, 1)), [np.eye(2), np.ones((1, 2))],
                                  ACC_Q_LOW)

    def test_one_dimensional_array_is_not_guessed(self):
        with pytest.raises(ValueError, match=r"B must be a 2-D array \(use shape \(k, 1\) for a "
                                             r"column\), got an array of shape \(2,\)"):
            mjls.MarkovJumpSystem(np.eye(2), [0, 1], np.eye(2), [[0.0]])

    def test_wrong_number_of_modes(self):
        with pytest.raises(ValueError, match="A must be one matrix or a sequence of 2 matrices "
                                             r"\(one per mode\), got 3"):
            mjls.MarkovJumpSystem([-np.eye(1)] * 3, 1, 1, ACC_Q_LOW)

    def test_complex_and_non_numeric(self):
        with pytest.raises(ValueError, match="A must be real"):
            mjls.MarkovJumpSystem([[1j]], 1, 1, [[0.0]])
        with pytest.raises(ValueError, match="A must be a real numeric array"):
            mjls.MarkovJumpSystem([["a"]], 1, 1, [[0.0]])

    def test_labels(self):
        with pytest.raises(ValueError, match="states must be a sequence of 2 strings"):
            acc_system(states=["only one"])
        with pytest.raises(ValueError, match="mode_names must be distinct"):
            acc_system(mode_names=["a", "a"])

    @pytest.mark.parametrize("dt", [-1, np.nan, "fast", None])
    def test_bad_dt(self, dt):
        with pytest.raises(ValueError, match="dt must be"):
            mjls.MarkovJumpSystem(-1, 1, 1, [[0.0]], dt=dt)


@pytest.mark.slow
def test_import_stays_light():
    code = ("import sys, mjls; heavy = [m for m in ('cvxpy', 'filterpy', 'piqp', 'clarabel', "
            "'dask') if m in sys.modules]; print(','.join(heavy))")
    out = subprocess.run([pysys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == ""


class TestPythonControlModels:
    A0, A1 = [[0, 1], [0, 0]], [[0, 1], [-1, -1]]
    B0, C0 = [[0], [1]], [[1, 0]]
    Q = ((-1, 1), (2, -2))

    def test_statespace_modes_give_the_same_system_as_arrays(self):
        sys = mjls.MarkovJumpSystem([control.ss(self.A0, self.B0, self.C0, 0),
                                     control.ss(self.A1, self.B0, self.C0, 0)],
                                    generator=self.Q, noise=0.1)
        ref = mjls.MarkovJumpSystem([self.A0, self.A1], self.B0, self.C0, self.Q, noise=0.1)
        for got, want in zip(sys.stacked, ref.stacked, strict=True):
            np.testing.assert_array_equal(got, want)
        assert sys.isctime() and sys.state_labels == ("x[0]", "x[1]")
        # mode(i) is the way back
        back = sys.mode(1)
        np.testing.assert_array_equal(back.A, self.A1)
        assert back.isctime()

    def test_transfer_functions_are_converted_by_control_ss(self):
        tfs = [control.tf([1], [1, 1]), control.tf([2], [1, 3])]
        sys = mjls.MarkovJumpSystem(tfs, generator=self.Q)
        for i, tf in enumerate(tfs):
            np.testing.assert_allclose(control.ss2tf(sys.mode(i)).num[0][0], tf.num[0][0])
            np.testing.assert_allclose(control.ss2tf(sys.mode(i)).den[0][0], tf.den[0][0])

    def test_one_model_for_every_mode(self):
        sys = mjls.MarkovJumpSystem(control.ss(self.A0, self.B0, self.C0, 0),
                                    generator=self.Q, noise=[[[1.0]], [[0.1]]])
        np.testing.assert_array_equal(sys.A[0], sys.A[1])

    def test_discrete_time_base_is_taken_and_checked(self):
        P = [[0.9, 0.1], [0.2, 0.8]]
        models = [control.ss(self.A0, self.B0, self.C0, 0, dt=0.1),
                  control.ss(self.A1, self.B0, self.C0, 0, dt=None)]  # None matches any
        assert mjls.MarkovJumpSystem(models, generator=P).dt == 0.1
        assert mjls.MarkovJumpSystem(models, generator=P, dt=0.1).dt == 0.1
        with pytest.raises(ValueError, match=r"A\[0\] has dt = 0.1, incompatible with dt = 0.2"):
            mjls.MarkovJumpSystem(models, generator=P, dt=0.2)
        mixed = [control.ss(self.A0, self.B0, self.C0, 0, dt=0.1),
                 control.ss(self.A1, self.B0, self.C0, 0)]
        with pytest.raises(ValueError, match=r"A\[1\] has dt = 0, incompatible with A\[0\]"):
            mjls.MarkovJumpSystem(mixed, generator=P)

    def test_signal_names_come_from_the_models_and_must_agree(self):
        named = [control.ss(A, self.B0, self.C0, 0, states=["gap", "dv"], inputs=["acc"],
                            outputs=["gap_meas"]) for A in (self.A0, self.A1)]
        sys = mjls.MarkovJumpSystem(named, generator=self.Q)
        assert (sys.state_labels, sys.input_labels, sys.output_labels) == (
            ("gap", "dv"), ("acc",), ("gap_meas",))
        assert sys.mode(0).state_labels == ["gap", "dv"]
        other = [named[0], control.ss(self.A1, self.B0, self.C0, 0, states=["p", "v"],
                                      inputs=["acc"], outputs=["gap_meas"])]
        with pytest.raises(ValueError, match=r"A\[1\] has state_labels \['p', 'v'\]"):
            mjls.MarkovJumpSystem(other, generator=self.Q)
        # explicit names win over the models'
        sys = mjls.MarkovJumpSystem(other, generator=self.Q, states=["s", "t"])
        assert sys.state_labels == ("s", "t")

    @pytest.mark.parametrize("models, args, match", [
        (lambda c: [c.ss([[0]], [[1]], [[1]], 1), c.ss([[0]], [[1]], [[1]], 0)], (),
         r"A\[0\] has a nonzero feedthrough D"),
        (lambda c: [c.ss([[0]], [[1]], [[1]], 0), c.ss(np.eye(2), np.ones((2, 1)),
                                                        np.ones((1, 2)), 0)], (),
         r"A\[1\] has \(states, inputs, outputs\) = \(2, 1, 1\)"),
        (lambda c: [c.ss([[0]], [[1]], [[1]], 0), [[0.0]]], (), "not both"),
        (lambda c: [c.ss([[0]], [[1]], [[1]], 0)] * 2, ([[-1, 1], [2, -2]],),
         "pass the generator by keyword"),
        (lambda c: [c.ss([[0]], [[1]], [[1]], 0)] * 2, ([[1.0]], [[1.0]], [[-1, 1], [2, -2]]),
         "B and C must not be given"),
    ])
    def test_bad_models_are_refused(self, models, args, match):
        kw = {} if args else {"generator": self.Q}
        with pytest.raises(ValueError, match=match):
            mjls.MarkovJumpSystem(models(control), *args, **kw)

    def test_arrays_still_need_b_c_and_a_generator(self):
        with pytest.raises(ValueError, match="B and C are required"):
            mjls.MarkovJumpSystem(np.eye(2), generator=self.Q)
        with pytest.raises(ValueError, match="generator is required"):
            mjls.MarkovJumpSystem(-1, 1, 1)

    def test_no_mode_indexing(self):
        # python-control's sys[i, j] selects channels; a mode index would clash
        sys = mjls.MarkovJumpSystem(-1, 1, 1, self.Q)
        with pytest.raises(TypeError):
            sys[0]


class TestDisplaySize:
    def large(self, shared_b=True):
        rng = np.random.default_rng(0)
        Q = np.ones((4, 4)) - 4 * np.eye(4)
        B = np.ones((8, 2)) if shared_b else [rng.standard_normal((8, 2)) for _ in range(4)]
        return mjls.MarkovJumpSystem([rng.standard_normal((8, 8)) for _ in range(4)], B,
                                     np.eye(3, 8), Q, noise=0.1 * np.eye(3),
                                     process_noise=np.eye(8))

    def test_a_large_system_is_summarised_in_both_views(self):
        sys = self.large()
        text, markup = repr(sys), sys._repr_html_()
        assert len(text) < 800 and len(markup) < 6000  # was 4913 and 97553 characters
        assert "all modes: B (8, 2), C (3, 8), noise (3, 3), process_noise (8, 8)" in text
        assert "per mode: A (8, 8)" in text and "describe(full=True)" in text
        assert "describe(full=True, html=True)" in markup
        assert sys._repr_latex_() is None

    def test_full_views_show_every_matrix_once(self):
        sys = self.large(shared_b=False)
        text = sys.describe(full=True)
        assert text.count("A = ") == 4 and text.count("B = ") == 4
        assert text.count("C = ") == 1 and text.count("process_noise = ") == 1
        html_full = sys.describe(full=True, html=True)
        assert html_full.count("<table") == 1 + 4 * 2 + 3

    def test_small_systems_print_in_full_with_shared_matrices_once(self):
        sys = acc_system(mode_names=["miss", "hit"])
        text = repr(sys)
        assert text == sys.describe(full=True)
        assert text.count("A = ") == 1 and text.count("C = ") == 2
        assert text.index("all modes:") < text.index("mode 0 ('miss'):")
        assert r"A_i = " in sys._repr_latex_() and r"C_{1}" in sys._repr_latex_()

    def test_the_bound_is_on_the_numbers_shown(self):
        # shared matrices count once: 8 modes sharing A (64 numbers) stays in full
        sys = mjls.MarkovJumpSystem(np.eye(8), np.ones((8, 1)), np.ones((1, 8)),
                                    np.ones((8, 8)) - 8 * np.eye(8))
        assert "A = " in repr(sys)
        assert mjls.model.DISPLAY_ENTRIES == 250

    @pytest.mark.parametrize("kw", [{"full": 1}, {"html": "yes"}])
    def test_flags_are_checked(self, kw):
        with pytest.raises(ValueError, match="must be True or False"):
            acc_system().describe(**kw)
