"""Tests compare numbers tightly, so they run JAX in float64.

The session shares one persistent compilation cache, in a temporary folder: the CLI calls, the
tunes and the subprocesses the tests start load the programs another test already compiled
instead of compiling them again (the user's own cache is never touched). Compiled programs
stay in memory across tests and modules; they are released only when the process nears the
kernel's limit on memory mappings (each XLA:CPU program holds about 15), where XLA's
compiler was seen to crash.

The fast suite (`-m "not slow"`, the default) compiles its programs at LLVM's lowest optimisation level
(`FAST_SUITE_XLA_FLAG`): most of its time is compiling programs it runs once, on short horizons. The
same HLO gives the same results up to rounding (every tolerance holds, to 1e-12 where a test asks).
The slow suite, which runs the long and multi-process jobs, compiles as a user's run does.
"""

import atexit
import gc
import os
import shutil
import tempfile
from pathlib import Path

import jax
import pytest

CACHE = tempfile.mkdtemp(prefix="remus-jax-test-xla-")
atexit.register(shutil.rmtree, CACHE, ignore_errors=True)
# Read by the CLI (experiments.cli) in this process and by every subprocess the tests start.
os.environ["REMUS_JAX_CACHE"] = CACHE
jax.config.update("jax_compilation_cache_dir", CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

jax.config.update("jax_enable_x64", True)


def _mapping_limit() -> int:
    try:
        return int(Path("/proc/sys/vm/max_map_count").read_text())
    except (OSError, ValueError):
        return 65530


MAPPINGS_RELEASE_AT = int(0.6 * _mapping_limit())
"""Release the compiled programs once the process holds this many memory mappings."""


def _mappings() -> int:
    try:
        with open("/proc/self/maps") as maps:
            return sum(1 for _ in maps)
    except OSError:
        return 0


MAX_WORKERS = 4
"""`-n auto` starts one pytest worker per core, at most this many (each holds its own JAX)."""


FAST_SUITE_XLA_FLAG = "--xla_backend_optimization_level=0"
"""Added to XLA_FLAGS for the fast suite (about a fifth less wall time on 2 cores), unless XLA_FLAGS
already sets an optimisation level."""


def pytest_configure(config):
    # Before any test module is imported, so before XLA's CPU backend reads XLA_FLAGS; the xdist workers
    # and the subprocesses the tests start inherit it.
    flags = os.environ.get("XLA_FLAGS", "")
    if config.getoption("markexpr", "") == "not slow" and "xla_backend_optimization_level" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {FAST_SUITE_XLA_FLAG}".strip()


def pytest_xdist_auto_num_workers(config):
    return max(1, min(os.cpu_count() or 1, MAX_WORKERS))


def pytest_collection_modifyitems(config, items):
    """The tests that read the session's tiny tune run on one worker (`--dist loadgroup`), so it runs once; so do a
    module's tests that share one of its module-scoped fixtures (a trimmed 6-DOF vehicle takes seconds to build)."""
    for item in items:
        if "tiny_tune" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.xdist_group("tiny_tune"))
            continue
        definitions = getattr(getattr(item, "_fixtureinfo", None), "name2fixturedefs", {})
        if any(definition.scope == "module" for chain in definitions.values() for definition in chain):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))


@pytest.fixture(autouse=True)
def _float64_again():
    """The CLI sets the precision globally; every test starts and ends in float64."""
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", True)


@pytest.fixture(autouse=True)
def _release_compiled_programs_near_the_mapping_limit():
    yield
    if _mappings() > MAPPINGS_RELEASE_AT:
        jax.clear_caches()
        gc.collect()


@pytest.fixture(scope="session")
def tiny_tune(tmp_path_factory):
    """`remus-jax tune` of `tiny.TINY_TOML` in float64, run once for all the tests that only read what it
    wrote: (folder, result.json, what it printed)."""
    import contextlib
    import io
    import json

    from experiments.cli import main
    from tiny import TINY_TOML

    root = tmp_path_factory.mktemp("tiny-tune")
    (root / "tiny.toml").write_text(TINY_TOML)
    folder, printed = root / "run", io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = main(["tune", "--config", str(root / "tiny.toml"), "--precision", "64", "--out", str(folder)])
    jax.config.update("jax_enable_x64", True)
    assert status == 0, printed.getvalue()
    return folder, json.loads((folder / "result.json").read_text()), printed.getvalue()
