"""A function of a few parameters compiled once, as an XLA program of its own, and called back from every program
that needs it.

A controller's design from its knobs (the H2 IMC filters, their Tustin and zero-order-hold discretisations, each
an unrolled elimination or a matrix exponential) is a small computation but a large program: in a default tune it
was a third to a half of every program that designs a cascade (the search's objective and gradient, its goals, the
held-out summaries, the landscape), and each compiled it again. `own_program(function)` compiles `function` and its
Jacobian together once; a traced call becomes a host callback to that program (`jax.pure_callback`), and its
derivative the Jacobian times the tangent, so forward and reverse mode both still work (`tests/test_programs.py`
checks both against the inlined function). A concrete call runs the program directly.
"""

from __future__ import annotations

from typing import Callable, TypeVar

import jax
import jax.numpy as jnp
import numpy as np

Result = TypeVar("Result")


def own_program(function: Callable[[jax.Array], Result]) -> Callable[[jax.Array], Result]:
    """`function(x)` of a vector `x` (a handful of entries; the result any pytree of float arrays), computed by
    one program of its own with its Jacobian in `x`; differentiable (its JVP is that Jacobian times the tangent)
    and vmappable (a batch of `x` calls the program once per entry)."""
    program = jax.jit(lambda x: (function(x), jax.jacfwd(function)(x)))

    def on_host(x):
        # Always a host array (a callback may be handed a device one), so that every call finds one compiled program.
        return program(np.asarray(x))

    def value_and_jacobian(x):
        if not isinstance(x, jax.core.Tracer):
            return on_host(x)
        return jax.pure_callback(on_host, jax.eval_shape(program, x), x, vmap_method="sequential")

    @jax.custom_jvp
    def call(x):
        return value_and_jacobian(x)[0]

    @call.defjvp
    def _jvp(primals, tangents):
        (x,), (dx,) = primals, tangents
        value, jacobian = value_and_jacobian(x)
        return value, jax.tree_util.tree_map(lambda J: jnp.tensordot(J, dx.astype(J.dtype), axes=1), jacobian)

    return call
