"""Cost of acerjax.fixed_point: its update alone, and a whole training step.

``update`` (default): one optimizer update vs optax.sgd (a cheap stand-in
gradient, so the optimizer's cost dominates) inside a ``lax.scan``, vmapped
over learners; prints µs per sequential step and the number of fusions
(≈ kernels on GPU) of the compiled scan.

``train-step``: a whole step on an MLP regression, the loss's gradient(s) plus
the update: Adam (one gradient), the fixed point with its two gradients from
two ``jax.value_and_grad`` calls, and from ``value_and_grads_at_anchor`` (one
``vmap``-ed call over the pair [θ, θ*]).

    python experiments/bench_fixed_point.py [steps]
    python experiments/bench_fixed_point.py --train-step [steps]

Runs unchanged on CPU and GPU.
"""

import functools
import re
import sys
import time

import jax
import jax.numpy as jnp
import optax

from acerjax.optim import fixed_point, value_and_grads_at_anchor

TRAIN_STEP = "--train-step" in sys.argv
ARGS = [a for a in sys.argv[1:] if a != "--train-step"]
STEPS = int(ARGS[0]) if ARGS else (500 if TRAIN_STEP else 2000)
REPEATS = 7


def best_seconds(fn, *args, repeats=3):
    """Best wall time of ``fn(*args)`` (compiled beforehand) over ``repeats``."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return min(times)


# -- update: the optimizer alone ------------------------------------------------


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


def bench_update():
    for learners, n_in, n_h, n_out in [
        (100, 36, 50, 6),
        (100, 17, 160, 6),
        (1, 36, 50, 6),
    ]:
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
            best = best_seconds(comp, ps, s, xs)
            print(
                f"learners={learners} net={n_in}-{n_h}-{n_out} {name:12s} "
                f"{best / STEPS * 1e6:8.1f} us/step  fusions={fusions}",
                flush=True,
            )


# -- train-step: gradients + update ----------------------------------------------


def mlp_params(key, sizes):
    keys = jax.random.split(key, len(sizes) - 1)
    return [
        {
            "w": jax.random.normal(k, (a, b)) / jnp.sqrt(a),
            "b": jnp.zeros(b),
        }
        for k, a, b in zip(keys, sizes[:-1], sizes[1:], strict=True)
    ]


def mlp_loss(p, x, y):
    for layer in p[:-1]:
        x = jnp.tanh(x @ layer["w"] + layer["b"])
    out = x @ p[-1]["w"] + p[-1]["b"]
    return 0.5 * jnp.mean(jnp.sum((out - y) ** 2, -1))


def adam_step(opt, carry, batch):
    p, s = carry
    loss, g = jax.value_and_grad(mlp_loss)(p, *batch)
    u, s = opt.update(g, s, p)
    return (optax.apply_updates(p, u), s), loss


def fixed_point_step(opt, vmap, carry, batch):
    p, s = carry
    loss, g, g_anchor = value_and_grads_at_anchor(mlp_loss, p, s, *batch, vmap=vmap)
    u, s = opt.update(g, s, p, grads_at_anchor=g_anchor)
    return (optax.apply_updates(p, u), s), loss


def scan_losses(step, p, s, xs, ys):
    return jax.lax.scan(step, (p, s), (xs, ys))[1]


def bench_train_step():
    for sizes, batch in [
        ((4, 20, 1), 1),  # the supervised demo's student, one sample per step
        ((36, 50, 6), 1),  # octopus-actor-sized
        ((32, 256, 256, 10), 64),
        ((784, 512, 512, 10), 128),
    ]:
        p = mlp_params(jax.random.key(0), sizes)
        key_x, key_y = jax.random.split(jax.random.key(1))
        xs = jax.random.normal(key_x, (STEPS, batch, sizes[0]))
        ys = jax.random.normal(key_y, (STEPS, batch, sizes[-1]))
        net = "-".join(map(str, sizes))
        adam, fp = optax.adam(1e-3), fixed_point()
        steps = {
            "adam": (adam, functools.partial(adam_step, adam)),
            "fixed_point, 2 calls": (
                fp,
                functools.partial(fixed_point_step, fp, False),
            ),
            "fixed_point, vmapped": (fp, functools.partial(fixed_point_step, fp, True)),
        }
        compiled = {}
        for name, (opt, step) in steps.items():
            run = jax.jit(
                lambda p, s, xs, ys, step=step: scan_losses(step, p, s, xs, ys)
            )
            s = opt.init(p)
            compiled[name] = (run.lower(p, s, xs, ys).compile(), s)
            jax.block_until_ready(compiled[name][0](p, s, xs, ys))  # warm up
        # Rounds alternate the three, so a load spike on a shared machine hits
        # all of them; the best round of each is kept.
        times = dict.fromkeys(compiled, float("inf"))
        for _ in range(REPEATS):
            for name, (comp, s) in compiled.items():
                start = time.perf_counter()
                jax.block_until_ready(comp(p, s, xs, ys))
                seconds = time.perf_counter() - start
                times[name] = min(times[name], seconds / STEPS * 1e6)
        print(
            f"net={net:16s} batch={batch:4d} "
            + "  ".join(f"{k}: {v:8.1f} us" for k, v in times.items())
            + f"  | fp/adam {times['fixed_point, 2 calls'] / times['adam']:.2f}"
            f" (vmapped {times['fixed_point, vmapped'] / times['adam']:.2f})",
            flush=True,
        )


if __name__ == "__main__":
    print(jax.devices(), jax.__version__, optax.__version__)
    bench_train_step() if TRAIN_STEP else bench_update()
