"""Finding and loading the built kernels (their XLA FFI targets), and what the build assumed of the CPU."""

from __future__ import annotations

import ctypes
import importlib.metadata
import importlib.util

import jax

from remus_jax.chunks import CORES



def _library() -> str | None:
    """The built kernel: beside this module (an editable install), or in the installed package when
    this module is imported from a source tree (e.g. the tests run from a checkout)."""
    spec = importlib.util.find_spec("remus_jax._cascade_kernel")
    if spec is not None and spec.origin is not None:
        return spec.origin
    for distribution in importlib.metadata.distributions(name="remus-jax"):
        for file in distribution.files or []:
            if file.parent.name == "remus_jax" and file.name.startswith("_cascade_kernel."):
                return str(file.locate())
    return None


def _cpu_flags() -> frozenset[str] | None:
    """The instruction-set flags of this CPU (/proc/cpuinfo), or None where they cannot be read."""
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return None


def _load() -> tuple[bool, str, str, int]:
    """Register the kernels' FFI targets; (loaded, why not, the instruction set the build assumed, its
    SIMD register width in bytes)."""
    path = _library()
    if path is None:
        return False, "the native kernel was not built (no C++ compiler when the package was installed?)", "", 0
    try:
        library = ctypes.CDLL(path)
        library.remus_kernel_isa.restype = ctypes.c_char_p
        isa, width = library.remus_kernel_isa().decode(), int(library.remus_kernel_vector_bytes())
    except (OSError, AttributeError) as error:
        return False, f"the native kernel at {path} could not be loaded: {error}", "", 0
    flags = _cpu_flags()
    if flags is not None and isa != "sse2" and isa not in flags:
        # Built with -march=native on another machine: its instructions would fault here.
        return False, (f"the native kernel at {path} was built for {isa}, which this CPU lacks; "
                       "reinstall the package on this machine (pip install .) to rebuild it"), isa, width
    try:
        for name, symbol in (("remus_cascade", "RemusCascade"), ("remus_cascade_tangents", "RemusCascadeTangents"),
                             ("remus_sixdof", "RemusSixDof"), ("remus_sixdof_tangents", "RemusSixDofTangents")):
            jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(library, symbol)), platform="cpu")
    except AttributeError as error:
        return False, f"the native kernel at {path} could not be loaded: {error}", isa, width
    return True, "", isa, width


LOADED, UNAVAILABLE_REASON, KERNEL_ISA, VECTOR_BYTES = _load()
"""Whether the kernels are loaded, why not, and what their build assumed of the CPU: the instruction set
("avx512f", "avx2", "avx" or "sse2") and the SIMD register width in bytes (vehicles per register:
VECTOR_BYTES / 4 in float32, / 8 in float64)."""


THREADS = CORES
"""CPU threads a kernel call spreads its vehicles over: every core this process may run on. A call runs
on one device; fleets are laid over several host devices only for the `lax.scan` path
(`remus_jax.fleet`), so the kernel never shares the cores with a copy of itself."""
