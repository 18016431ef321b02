"""Shared fixtures. PoCL reads its thread cap once, so it is set before anything loads it."""

import os

os.environ.setdefault("POCL_MAX_PTHREAD_COUNT", "2")

import pytest  # noqa: E402

#: The timeout (s) of a test whose module and function name none: any test can hang (a
#: thread that never wakes, an OpenCL wait), and a hung test must fail, not stall the run.
DEFAULT_TIMEOUT_S = 120


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(DEFAULT_TIMEOUT_S))


@pytest.fixture(scope="session")
def device():
    """The OpenCL device tests run on (PoCL's CPU device on a machine without a GPU)."""
    from taskgraph import open_device

    return open_device(pocl_threads=None)
