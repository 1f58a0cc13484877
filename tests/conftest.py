"""Shared test configuration: Agg backend, closed figures, seeded rng, slow marker,
hypothesis profiles.

* ``--runslow`` runs the tests marked ``@pytest.mark.slow``; without it they are
  skipped (reported by ``-ra``), so ``pytest -q`` stays a few minutes.
* Hypothesis: with the environment variable ``CI`` set (``.ci/run`` sets it) the
  ``"ci"`` profile is loaded: ``derandomize=True`` (the same examples on every run, so
  a red CI run is reproducible and a green one is not luck), no example database,
  ``max_examples=50`` for property tests that do not state their own count (those that
  do keep it: 25 in ``tests/model/test_properties.py``, 40 in ``tests/test_fit.py``,
  20 and 10 in ``tests/theories/test_properties.py``).
  Locally the ``"dev"`` profile keeps hypothesis' random search.
  ``HYPOTHESIS_PROFILE=ci`` (or ``dev``) overrides the choice.
"""

import os

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

settings.register_profile("ci", derandomize=True, database=None, max_examples=50,
                          deadline=None, print_blob=True)
settings.register_profile("dev", deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE")
                      or ("ci" if os.environ.get("CI") else "dev"))


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False, help="run slow tests")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def interrupt_at_save(monkeypatch):
    """``arm(n=3)``: the streamed profiles' ``n``-th checkpoint save raises
    KeyboardInterrupt (a Ctrl-C between two windows); ``arm.disarm()`` restores it."""
    import granshear.measure.profiles_stream as ps

    real = ps._save_state

    def arm(n=3):
        saves = {"n": 0}

        def interrupted(folder, **arrays):
            saves["n"] += 1
            if saves["n"] == n:
                raise KeyboardInterrupt
            return real(folder, **arrays)

        monkeypatch.setattr(ps, "_save_state", interrupted)

    arm.disarm = lambda: monkeypatch.setattr(ps, "_save_state", real)
    return arm


@pytest.fixture
def rng():
    return np.random.default_rng(20011307)


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import matplotlib.pyplot as plt

    plt.close("all")
