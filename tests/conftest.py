"""Tests compare numbers tightly, so they run JAX in float64."""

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
