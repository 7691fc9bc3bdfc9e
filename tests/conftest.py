"""Test-session setup: CPU backend, and float64 per test.

JAX starts in float32 (what users get).  A test marked ``@pytest.mark.x64`` (or a module with
``pytestmark = pytest.mark.x64``) runs its setup, call and teardown with ``jax_enable_x64`` on, restored to the
previous value after each phase; a fixture that builds float64 arrays must be used only by x64 tests (module
fixtures are set up inside the first test that asks for them).  Any other test that leaves x64 switched on
fails: neither a test nor the library may flip it for the tests that follow.
"""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import pytest  # noqa: E402


def _x64_phase(item):
    """Run one phase of ``item`` in float64 if it is marked x64, else check that it leaves x64 off."""
    if item.get_closest_marker("x64") is None:
        outcome = yield
        if jax.config.jax_enable_x64:
            jax.config.update("jax_enable_x64", False)
            if outcome.excinfo is None:
                outcome.force_exception(AssertionError(f"{item.nodeid} left jax_enable_x64 on (mark it x64, or the "
                                                       "library flipped it)"))
        return
    before = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", before)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_setup(item):
    yield from _x64_phase(item)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item):
    yield from _x64_phase(item)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_teardown(item):
    yield from _x64_phase(item)

