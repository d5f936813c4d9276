"""Shared test configuration: seeded hypothesis, optional-dependency markers, slow doctests."""

import importlib.util
import os

import matplotlib
import pytest
from hypothesis import HealthCheck, settings

matplotlib.use("Agg")

settings.register_profile(
    "mjls",
    derandomize=True,
    deadline=None,
    max_examples=int(os.environ.get("MJLS_HYPOTHESIS_EXAMPLES", "30")),
    suppress_health_check=[HealthCheck.too_slow],
    print_blob=True,
)
settings.load_profile("mjls")


def requires(module: str):
    """Skip a test, with the reason, when an optional dependency is missing."""
    return pytest.mark.skipif(
        importlib.util.find_spec(module) is None, reason=f"{module} is not installed"
    )


#: Doctests that run the ACC case study end to end (seconds each on two cores): they are
#: run with the ``slow`` tests (``pytest -m ""``), not by the default command.
SLOW_DOCTESTS = frozenset({
    "mjls.acc.baselines.learn_linear_policy",
    "mjls.acc.detector_study.DetectorSweep",
    "mjls.acc.detector_study.DetectorSweep.plot",
    "mjls.acc.detector_study.DetectorSweep.table",
    "mjls.acc.detector_study.detector_sweep",
    "mjls.acc.figures.plot_scenario",
    "mjls.acc.hinf.HinfDesign",
    "mjls.acc.hinf.hinf_controller",
    "mjls.acc.hinf.hinf_design",
    "mjls.acc.report.paper_claims",
    "mjls.acc.study.run_study",
    "mjls.acc.study.write_results",
    "mjls.acc.sweep.misdetection_sweep",
})


@pytest.hookimpl(tryfirst=True)      # before ``-m`` deselects by marker
def pytest_collection_modifyitems(config, items):
    for item in items:
        if isinstance(item, pytest.DoctestItem) and item.name in SLOW_DOCTESTS:
            item.add_marker(pytest.mark.slow)
