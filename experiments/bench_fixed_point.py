"""Hot-loop cost of acerjax.fixed_point vs optax.sgd, vmapped over learners.

Runs unchanged on CPU (small) and GPU. Prints µs per sequential step and the
number of fusions (≈ kernels on GPU) in the compiled scan, side by side.
    python bench_fixed_point.py [steps]
"""

import functools
import re
import sys
import time

import jax
import jax.numpy as jnp
import optax

from acerjax.optim import fixed_point

STEPS = int(sys.argv[1]) if len(sys.argv) > 1 else 2000


def params(key, n_in, n_h, n_out):
    k1, k2 = jax.random.split(key)
    return {
        "w1": jax.random.normal(k1, (n_in, n_h)),
        "b1": jnp.zeros(n_h),
        "w2": jnp.zeros((n_h, n_out)),
        "b2": jnp.zeros(n_out),
    }


def grad(p, x):  # a cheap stand-in gradient, so the optimizer's cost dominates
    return jax.tree.map(lambda q: 0.01 * q + x, p)


def make(opt, fp):
    def step(carry, x):
        p, s = carry
        extra = {"grads_at_anchor": grad(s.anchor, x)} if fp else {}
        u, s = opt.update(grad(p, x), s, p, **extra)
        return (optax.apply_updates(p, u), s), None

    return jax.jit(lambda p, s, xs: jax.lax.scan(jax.vmap(step), (p, s), xs)[0])


print(jax.devices(), jax.__version__, optax.__version__)
for learners, n_in, n_h, n_out in [(100, 36, 50, 6), (100, 17, 160, 6), (1, 36, 50, 6)]:
    keys = jax.random.split(jax.random.key(0), learners)
    ps = jax.vmap(functools.partial(params, n_in=n_in, n_h=n_h, n_out=n_out))(keys)
    xs = jax.random.normal(jax.random.key(1), (STEPS, learners)) * 1e-3
    for name, opt, fp in [
        ("sgd", optax.sgd(1e-3), False),
        ("fixed_point", fixed_point(), True),
    ]:
        s = jax.vmap(opt.init)(ps)
        comp = make(opt, fp).lower(ps, s, xs).compile()
        fusions = len(re.findall(r"^\s*\S+ = \S+ fusion\(", comp.as_text(), re.M))
        jax.block_until_ready(comp(ps, s, xs))
        best = min(
            (
                lambda t: (
                    jax.block_until_ready(comp(ps, s, xs)),
                    time.perf_counter() - t,
                )[1]
            )(time.perf_counter())
            for _ in range(3)
        )
        print(
            f"learners={learners} net={n_in}-{n_h}-{n_out} {name:12s} "
            f"{best / STEPS * 1e6:8.1f} us/step  fusions={fusions}",
            flush=True,
        )
