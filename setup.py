"""Builds the native fleet kernels (remus_jax/native/cascade_kernel.cc, sixdof_kernel.cc) with the system's C++ compiler.

The extension is optional: without a compiler the package installs, and
`remus_jax.native` reports the kernel as unavailable, so fleets run on the lax.scan path.
The XLA FFI headers come from jaxlib (a build requirement in pyproject.toml).
"""

import importlib.util
import os

from setuptools import Extension, setup


def ffi_include_dir() -> str:
    spec = importlib.util.find_spec("jaxlib")
    return os.path.join(os.path.dirname(spec.origin), "include") if spec and spec.origin else ""


setup(
    ext_modules=[
        Extension(
            "remus_jax._cascade_kernel",
            sources=["remus_jax/native/cascade_kernel.cc", "remus_jax/native/sixdof_kernel.cc"],
            depends=["remus_jax/native/kernel_common.h"],
            include_dirs=[ffi_include_dir()],
            language="c++",
            # Built on the machine it runs on (pip install .), so the host's vector units are used: the
            # SIMD width follows the target (kernel_common.h), and remus_jax.native refuses a build whose
            # instruction set this CPU lacks. No debug information: it only slows the build.
            extra_compile_args=["-std=c++17", "-O3", "-g0", "-march=native", "-fno-math-errno", "-fno-trapping-math",
                                "-Wno-return-type", "-Wno-sign-compare", "-pthread"],
            extra_link_args=["-pthread"],
            optional=True,
        )
    ]
)
