"""Tests compare numbers tightly, so they run JAX in float64."""

import gc
import os

import jax
import pytest

# CLI calls in the tests do not write to the user's compilation cache.
os.environ["REMUS_JAX_CACHE"] = ""

jax.config.update("jax_enable_x64", True)


@pytest.fixture(autouse=True)
def _float64_again():
    """The CLI sets the precision globally; every test starts and ends in float64."""
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", True)


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Each test module's compiled XLA programs are released when it ends: one process compiling
    the whole suite's programs was seen to crash inside XLA's compiler late in the run."""
    yield
    jax.clear_caches()
    gc.collect()
