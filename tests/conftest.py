"""Test setup: x64, Agg, where the experimental data come from, and the test tiers (end of file).

Data tests read the offline mirror ``NECKJAX_DATA_MIRROR`` (default ``../shared/data`` beside the
repository, as on CI). When neither that mirror nor the data's origin (raw.githubusercontent.com)
is reachable, a test that needs a data file is **skipped** with one reason (below) instead of
failing with ``DataNotFoundError``, unless ``CI`` is set (``CI=true``): there a missing mirror
is a broken CI set-up and those tests **fail**.
"""

import os
import socket

import pytest

_DEFAULT_MIRROR = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data")
if "NECKJAX_DATA_MIRROR" not in os.environ and os.path.isdir(_DEFAULT_MIRROR):
    os.environ["NECKJAX_DATA_MIRROR"] = _DEFAULT_MIRROR

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib

matplotlib.use("Agg")

_CI = os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")
_ORIGIN = ("raw.githubusercontent.com", 443)


def pytest_configure(config):
    """One CPU per test process, set before any test starts JAX's backend: each pytest-xdist
    worker (gw0 -> the first CPU, gw1 -> the second, ...) or a serial run; never the xdist
    controller, whose workers inherit its CPUs. XLA's intra-op pool then has one thread, which
    rules out jaxlib 0.10's deadlock of batched LAPACK calls that wait on their own pool
    (neckjax/core/threads.py; it hung the design gradient check) and keeps two workers from
    oversubscribing two cores. NECKJAX_TEST_PIN=0 leaves the affinity alone."""
    if os.environ.get("NECKJAX_TEST_PIN", "1") == "0":
        return
    worker = getattr(config, "workerinput", None)
    if worker is None and (config.getoption("numprocesses", None) or 0):
        return  # the controller of pytest -n N
    from neckjax.core.threads import pin_to_one_cpu

    slot = int(worker["workerid"].lstrip("gw")) if worker else 0
    pin_to_one_cpu(slot)


def _data_source() -> str | None:
    """Where data come from ("mirror DIR", "origin"), or None when neither is reachable."""
    m = os.environ.get("NECKJAX_DATA_MIRROR", "").strip()
    if m:
        return f"mirror {m}" if os.path.isdir(m) else None
    try:
        socket.create_connection(_ORIGIN, timeout=3).close()
        return "origin"
    except OSError:
        return None


_SOURCE = _data_source()
SKIP_REASON = (
    "experimental data unavailable: no data mirror (NECKJAX_DATA_MIRROR unset and no "
    f"{os.path.normpath(_DEFAULT_MIRROR)}) and the origin {_ORIGIN[0]} is unreachable; set "
    "NECKJAX_DATA_MIRROR to a folder laid out as <dataset>/raw/<file> to run these tests"
)
if _SOURCE is None and os.environ.get("NECKJAX_DATA_MIRROR", "").strip():
    SKIP_REASON = (f"experimental data unavailable: NECKJAX_DATA_MIRROR="
                   f"{os.environ['NECKJAX_DATA_MIRROR']} is not a folder")


def _skip_when_no_data():
    """Outside CI with no data source: ``datasets.fetch`` skips the calling test (one reason).
    ``pytest.skip`` raises a BaseException, so it passes through the CLI's error handling. A fetch
    from a mirror that exists (tests' fake mirrors) or with an explicit downloader runs as usual."""
    from neckjax.io import datasets as D

    real = D.fetch

    def fetch(dataset_name, filename, *, downloader=None):
        D.dataset(dataset_name).file(filename)  # unknown names still raise KeyError
        m = D.mirror_dir()
        if downloader is None and not (m is not None and m.is_dir()):
            pytest.skip(SKIP_REASON)
        return real(dataset_name, filename, downloader=downloader)

    D.fetch = fetch


if _SOURCE is None and not _CI:
    _skip_when_no_data()


def pytest_report_header(config):
    if _SOURCE is not None:
        return f"neckjax data: {_SOURCE}"
    if _CI:
        return "neckjax data: NONE REACHABLE and CI is set: data tests will FAIL"
    return "neckjax data: none reachable: data tests are skipped (" + SKIP_REASON + ")"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Outside CI, a test that failed only because a data file is unavailable is reported as
    skipped (one reason for all); any other failure, and every failure under CI, stands."""
    outcome = yield
    if _CI or call.excinfo is None:
        return
    from neckjax.io.datasets import DataNotFoundError

    m = os.environ.get("NECKJAX_DATA_MIRROR", "").strip()
    if not (m and os.path.isdir(m)) and call.excinfo.errisinstance(FileNotFoundError):
        # a test that reads a mirror file by path (MIRROR / ...) while there is no mirror
        e = call.excinfo.value
        f = str(getattr(e, "filename", "") or e)
        if "NECKJAX_DATA_MIRROR-unset" in f or (m and m in f):
            _as_skipped(outcome.get_result(), item)
            return
    if _SOURCE is not None:
        return
    # a notebook (nbclient) reports the kernel's exception by name in its message
    notebook = type(call.excinfo.value).__name__ == "CellExecutionError" and (
        "DataNotFoundError" in str(call.excinfo.value))
    if call.excinfo.errisinstance(DataNotFoundError) or notebook:
        _as_skipped(outcome.get_result(), item)


def _as_skipped(rep, item):
    rep.outcome = "skipped"
    rep.longrepr = (str(item.path), item.location[1] or 0, "Skipped: " + SKIP_REASON)


# -- test tiers -------------------------------------------------------------------------------
# CI runs two commands (.ci/run): the README's fast tier, `pytest -m "not slow"`, then the rest,
# `pytest -m "slow or e2e"`. Every ``e2e`` test (end-to-end CLI, notebook and parallel-backend
# runs) is also ``slow``, so it runs once, in the second command; tests/test_tiers.py checks that
# the two commands partition the suite.
TIER_MARKS: dict[str, frozenset[str]] = {}  # node id -> marker names, every collected test


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Add ``slow`` to every ``e2e`` test and record each test's markers before ``-m`` deselects."""
    for item in items:
        if item.get_closest_marker("e2e") is not None and item.get_closest_marker("slow") is None:
            item.add_marker(pytest.mark.slow)
        TIER_MARKS[item.nodeid] = frozenset(m.name for m in item.iter_markers())
    # the slow tier's most direct correctness checks first, so a time budget (below) cuts the
    # end-to-end runs before the gradient, reference and round-trip checks
    items.sort(key=lambda it: _PRIORITY.get(it.path.name, len(_PRIORITY)))


_PRIORITY = {name: i for i, name in enumerate([
    "test_gradients.py", "test_run_config.py", "test_reference.py", "test_thesis_tables.py",
    "test_dynamics.py", "test_solvers.py", "test_muscles.py", "test_injury.py",
    "test_peak_grid.py", "test_peak_windows.py", "test_population.py", "test_fit.py", "test_mixed.py",
    "test_design.py", "test_sensitivity.py", "test_fit_resume.py",
])}


# -- CI time budget ----------------------------------------------------------------------------
# NECKJAX_TEST_BUDGET_S (seconds, per pytest process): once spent, the remaining tests are
# skipped, each naming the budget, so a run cannot outlast CI's hard time limit. .ci/run sets it
# for its second command only; unset (the default) runs everything.
_BUDGET_S = float(os.environ.get("NECKJAX_TEST_BUDGET_S", "0") or 0)
_START = __import__("time").monotonic()


def pytest_runtest_setup(item):
    import time

    if _BUDGET_S and time.monotonic() - _START > _BUDGET_S:
        pytest.skip(f"CI time budget NECKJAX_TEST_BUDGET_S={_BUDGET_S:.0f} s spent; this check "
                    "runs without the budget (python -m pytest -m 'slow or e2e')")


# -- memory mappings of compiled programs -----------------------------------------------------
# A test process compiles hundreds of programs and XLA:CPU keeps each kernel's code in a mapping
# of its own: a long-lived pytest-xdist worker reached Linux's vm.max_map_count (65530) after
# ~60 min of the slow tier and died (an abort inside serialize_executable, a segfault in a
# jitted call), failing whichever test ran then (neckjax/core/mappings.py). Between tests, a
# process past half the cap drops its compiled programs; results are unchanged, only the next
# compile of each is paid again.
def pytest_runtest_teardown(item, nextitem):
    from neckjax.core.mappings import release_if_crowded

    release_if_crowded(0.5)
