"""Online regression benchmark: the fixed-point step-size vs tuned baselines.

A two-layer sigmoid MLP (the paper's networks: sigmoid hidden units, linear
output, biases everywhere, hidden weights N(0, 1), output weights 0) learns a
fixed random teacher MLP from one noisy sample per step. Every optimizer sees
exactly the same samples (the seed fixes the student's init and the sample
stream). Compared, 10 seeds vmapped:

* ``acerjax.fixed_point`` from the blind β₀ = 1 (h̄ rules ``max``, the default,
  and the annealing variants ``decay``/``current``);
* constant SGD over a factor-2 grid, Adam over a factor-2 grid;
* ``optax.contrib`` prodigy, dog, mechanize(sgd) and schedule_free_sgd at their
  defaults.

Writes ``<out>/supervised_fixed_point_results.md`` (final test loss, mean ± std
over seeds) and ``<out>/figures/supervised_fixed_point_{step_size,loss}.png``,
and prints the table.

    python experiments/supervised_fixed_point.py            # default, ~1-3 min CPU
    python experiments/supervised_fixed_point.py --steps 4000 --out /tmp/fp
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import platform
import sys
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm import tqdm

from acerjax.optim import fixed_point


@dataclasses.dataclass(frozen=True)
class Config:
    steps: int = 20_000
    seeds: int = 10
    input_dim: int = 4
    hidden: int = 20
    teacher_hidden: int = 8
    noise: float = 0.5
    chunks: int = 40
    test_size: int = 2000
    sgd_log2_lr: tuple[int, int] = (-10, 0)  # inclusive range of log₂ β
    adam_log2_lr: tuple[int, int] = (-12, -2)
    problem_seed: int = 1234
    out: str = "docs"

    def __post_init__(self):
        for name in (
            "steps",
            "seeds",
            "input_dim",
            "hidden",
            "teacher_hidden",
            "chunks",
            "test_size",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.steps % self.chunks:
            raise ValueError(f"steps ({self.steps}) must be a multiple of chunks")
        if self.noise < 0:
            raise ValueError(f"noise must be >= 0, got {self.noise}")
        for name in ("sgd_log2_lr", "adam_log2_lr"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"{name} must be (low, high) with low <= high")


# -- The problem ----------------------------------------------------------------


def mlp(params: dict, x: jax.Array) -> jax.Array:
    """Two-layer perceptron, sigmoid hidden units, linear output; x: [..., D]."""
    return jax.nn.sigmoid(x @ params["w1"] + params["b1"]) @ params["w2"] + params["b2"]


def make_problem(config: Config) -> dict:
    """The teacher and a test set, built eagerly (as jit constants XLA would
    constant-fold the RNG, which compiles slowly)."""
    k = jax.random.split(jax.random.key(config.problem_seed), 4)
    d, th = config.input_dim, config.teacher_hidden
    teacher = {
        "w1": 2.0 * jax.random.normal(k[0], (d, th)),
        "b1": jax.random.normal(k[1], (th,)),
        "w2": 2.0 * jax.random.normal(k[2], (th,)),
        "b2": jnp.zeros(()),
    }
    x_test = jax.random.normal(k[3], (config.test_size, d))
    return {"teacher": teacher, "x_test": x_test, "y_test": mlp(teacher, x_test)}


def init_student(config: Config, key: jax.Array) -> dict:
    k1, k2 = jax.random.split(key)
    return {
        "w1": jax.random.normal(k1, (config.input_dim, config.hidden)),
        "b1": jax.random.normal(k2, (config.hidden,)),
        "w2": jnp.zeros((config.hidden,)),
        "b2": jnp.zeros(()),
    }


def sample(config: Config, problem: dict, key: jax.Array):
    kx, kn = jax.random.split(key)
    x = jax.random.normal(kx, (config.input_dim,))
    return x, mlp(problem["teacher"], x) + config.noise * jax.random.normal(kn, ())


def sample_loss(params: dict, x: jax.Array, y: jax.Array) -> jax.Array:
    return 0.5 * (mlp(params, x) - y) ** 2


def test_loss(params: dict, problem: dict) -> jax.Array:
    """Excess risk ½E(f − f*)² on the test set."""
    return 0.5 * jnp.mean((mlp(params, problem["x_test"]) - problem["y_test"]) ** 2)


# -- Methods ------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Method:
    name: str
    make: Callable[[jax.Array], optax.GradientTransformation]  # hyperparam -> opt
    hparams: np.ndarray  # one run per entry (a dummy 0 for untuned methods)
    labels: tuple[str, ...]
    fixed_point: bool = False
    eval_params: Callable[[Any, Any], Any] = lambda params, state: params


def make_methods(config: Config) -> list[Method]:
    sgd_lrs = 2.0 ** np.arange(config.sgd_log2_lr[0], config.sgd_log2_lr[1] + 1)
    adam_lrs = 2.0 ** np.arange(config.adam_log2_lr[0], config.adam_log2_lr[1] + 1)
    one = np.zeros(1)
    c = optax.contrib
    methods = [
        Method(
            f"fixed_point[{s}]",
            lambda h, s=s: fixed_point(scaling=s),
            one,
            ("β₀=1",),
            fixed_point=True,
        )
        for s in ("max", "decay", "current")
    ]
    methods += [
        Method(
            "sgd", optax.sgd, sgd_lrs, tuple(f"β=2^{int(np.log2(v))}" for v in sgd_lrs)
        ),
        Method(
            "adam",
            optax.adam,
            adam_lrs,
            tuple(f"lr=2^{int(np.log2(v))}" for v in adam_lrs),
        ),
        Method("prodigy", lambda h: c.prodigy(), one, ("defaults",)),
        Method("dog", lambda h: c.dog(), one, ("defaults",)),
        Method(
            "mechanize(sgd)",
            lambda h: c.mechanize(optax.sgd(1.0)),
            one,
            ("sgd(1.0), defaults",),
        ),
        Method(
            "schedule_free_sgd",
            lambda h: c.schedule_free_sgd(),
            one,
            ("defaults; eval at x",),
            eval_params=lambda p, s: c.schedule_free_eval_params(s, p),
        ),
    ]
    return methods


# -- Running ------------------------------------------------------------------


def make_runner(config: Config, method: Method):
    """jitted (hparams [H], params [H,S], state [H,S], keys [S,C]) → one chunk."""

    def run_one(h, params, state, keys, problem):
        opt = method.make(h)

        def sgd_step(carry, key):
            params, state = carry
            x, y = sample(config, problem, key)
            grads = jax.grad(sample_loss)(params, x, y)
            extra = {}
            if method.fixed_point:
                extra["grads_at_anchor"] = jax.grad(sample_loss)(state.anchor, x, y)
            updates, state = opt.update(grads, state, params, **extra)
            trace = state.step_size if method.fixed_point else jnp.zeros(())
            return (optax.apply_updates(params, updates), state), trace

        (params, state), trace = jax.lax.scan(sgd_step, (params, state), keys)
        loss = test_loss(method.eval_params(params, state), problem)
        return params, state, trace, loss

    over_seeds = jax.vmap(run_one, in_axes=(None, 0, 0, 0, None))
    return jax.jit(jax.vmap(over_seeds, in_axes=(0, 0, 0, None, None)))


def run_method(config, method, problem, init_params, data_keys, bar):
    hparams = jnp.asarray(method.hparams, jnp.float32)
    n_h = hparams.shape[0]

    def init(h, p):
        return method.make(h).init(p)

    states = jax.vmap(lambda h: jax.vmap(lambda p: init(h, p))(init_params))(hparams)
    params = jax.tree.map(lambda x: jnp.broadcast_to(x, (n_h, *x.shape)), init_params)
    runner = make_runner(config, method)
    chunk = config.steps // config.chunks
    traces, losses = [], []
    bar.set_description(method.name)
    start = time.perf_counter()
    for i in range(config.chunks):
        keys = data_keys[:, i * chunk : (i + 1) * chunk]
        params, states, trace, loss = runner(hparams, params, states, keys, problem)
        traces.append(np.asarray(trace))
        losses.append(np.asarray(loss))
        bar.update(1)
    return {
        "trace": np.concatenate(traces, axis=-1),  # [H, S, T]
        "loss_curve": np.stack(losses, axis=-1),  # [H, S, chunks]
        "final": np.asarray(losses[-1]),  # [H, S]
        "seconds": time.perf_counter() - start,
    }


def summarise(methods, results):
    """Rows (name, label, mean, std, n_diverged) with NaN/inf runs counted."""
    rows = []
    for m in methods:
        final = results[m.name]["final"]
        for label, per_seed in zip(m.labels, final, strict=True):
            ok = np.isfinite(per_seed)
            mean = float(np.mean(per_seed)) if ok.all() else float("inf")
            std = float(np.std(per_seed)) if ok.all() else float("nan")
            rows.append((m.name, label, mean, std, int((~ok).sum())))
    return rows


def format_table(rows, config, best_sgd):
    lines = [
        "| method | setting | final test loss (mean ± std) | / best constant"
        " | diverged |",
        "|---|---|---|---|---|",
    ]
    for name, label, mean, std, bad in rows:
        loss = f"{mean:.4g} ± {std:.2g}" if np.isfinite(mean) else "diverged"
        ratio = f"{mean / best_sgd:.3f}" if np.isfinite(mean) else "—"
        lines.append(f"| {name} | {label} | {loss} | {ratio} | {bad}/{config.seeds} |")
    return "\n".join(lines)


def plot(config, methods, results, best_sgd_lr, out_dir):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(os.path.join(out_dir, "figures"), exist_ok=True)
    t = np.arange(1, config.steps + 1)
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for m in methods:
        if m.fixed_point:
            beta = results[m.name]["trace"][0]  # [S, T]
            ax.plot(t, np.exp(np.mean(np.log(beta), axis=0)), label=m.name)  # eq. 21
    ax.axhline(best_sgd_lr, color="k", ls="--", lw=1, label="best constant β")
    ax.set(
        xscale="log",
        yscale="log",
        xlabel="step",
        ylabel=f"β (geometric mean, {config.seeds} seeds)",
        title="Fixed-point step-size, online MLP regression",
    )
    ax.legend()
    fig.tight_layout()
    fig.savefig(
        os.path.join(out_dir, "figures", "supervised_fixed_point_step_size.png"),
        dpi=120,
    )

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    steps = np.arange(1, config.chunks + 1) * (config.steps // config.chunks)
    for m in methods:
        curve = results[m.name]["loss_curve"]  # [H, S, chunks]
        mean = np.mean(curve, axis=1)
        finals = np.where(np.isfinite(mean[:, -1]), mean[:, -1], np.inf)
        best = int(np.argmin(finals))
        label = m.name if len(m.labels) == 1 else f"{m.name} ({m.labels[best]})"
        ls = "-" if m.fixed_point else "--"
        ax.plot(steps, mean[best], ls=ls, label=label)
    ax.set(
        xscale="log",
        yscale="log",
        xlabel="step",
        ylabel="test loss ½E(f−f*)²",
        title=f"Online MLP regression (mean of {config.seeds} seeds; grids: best)",
    )
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(
        os.path.join(out_dir, "figures", "supervised_fixed_point_loss.png"), dpi=120
    )
    plt.close("all")


def main(argv=None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for field in dataclasses.fields(Config):
        flag = "--" + field.name.replace("_", "-")
        if isinstance(field.default, tuple):
            parser.add_argument(flag, type=int, nargs=2, default=field.default)
        else:
            parser.add_argument(flag, type=type(field.default), default=field.default)
    args = parser.parse_args(argv)
    config = Config(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in vars(args).items()}
    )

    problem = make_problem(config)
    key_init, key_data = jax.vmap(jax.random.split, out_axes=1)(
        jax.random.split(jax.random.key(0), config.seeds)
    )
    init_params = jax.vmap(lambda k: init_student(config, k))(key_init)
    data_keys = jax.vmap(lambda k: jax.random.split(k, config.steps))(
        key_data
    )  # [S, T]

    methods = make_methods(config)
    wall = time.perf_counter()
    results = {}
    with tqdm(total=len(methods) * config.chunks, unit="chunk") as bar:
        for m in methods:
            results[m.name] = run_method(
                config, m, problem, init_params, data_keys, bar
            )
    wall = time.perf_counter() - wall

    rows = summarise(methods, results)
    sgd_rows = [r for r in rows if r[0] == "sgd"]
    sgd_means = np.array([r[2] for r in sgd_rows])
    best_idx = int(np.argmin(sgd_means))
    best_sgd, median_sgd = float(sgd_means[best_idx]), float(np.median(sgd_means))
    sgd = next(m for m in methods if m.name == "sgd")
    best_sgd_lr = float(sgd.hparams[best_idx])
    table = format_table(rows, config, best_sgd)
    fp_rows = {r[0]: r[2] for r in rows if r[0].startswith("fixed_point")}
    ratios = "\n".join(
        f"- {name}: {v / best_sgd:.3f} × best constant (β={best_sgd_lr:g}), "
        f"{v / median_sgd:.3f} × grid median"
        for name, v in fp_rows.items()
    )
    now = datetime.datetime.now().astimezone()
    meta = (
        f"- command: `python experiments/supervised_fixed_point.py "
        f"{' '.join(sys.argv[1:] if argv is None else argv)}`\n"
        f"- date: {now.isoformat(timespec='seconds')}\n"
        f"- device: {jax.devices()[0].device_kind} ({jax.default_backend()}), "
        f"{os.cpu_count()} cores, {platform.processor() or platform.machine()}\n"
        f"- jax {jax.__version__}, optax {optax.__version__}; wall time {wall:.0f} s"
        f" (load average at the end {os.getloadavg()[0]:.1f}: the machine is"
        " shared, so times are indicative)\n"
        f"- config: {dataclasses.asdict(config)}"
    )
    checkpoints = [t for t in (10, 100, 1000, 10_000) if t < config.steps]
    checkpoints.append(config.steps)
    beta_lines = ["| method | " + " | ".join(f"t={t}" for t in checkpoints) + " |"]
    beta_lines.append("|---" * (len(checkpoints) + 1) + "|")
    for m in methods:
        if m.fixed_point:
            beta = np.exp(np.mean(np.log(results[m.name]["trace"][0]), axis=0))
            cells = " | ".join(f"{beta[t - 1]:.3g}" for t in checkpoints)
            beta_lines.append(f"| {m.name} | {cells} |")
    report = (
        "# Online MLP regression: fixed-point step-size vs baselines (generated)\n\n"
        f"{meta}\n\n{table}\n\nFixed-point ratios (final loss):\n{ratios}\n\n"
        "Fixed-point β̄ (geometric mean over seeds, eq. 21) at step t:\n\n"
        + "\n".join(beta_lines)
        + "\n"
    )
    os.makedirs(config.out, exist_ok=True)
    with open(os.path.join(config.out, "supervised_fixed_point_results.md"), "w") as f:
        f.write(report)
    plot(config, methods, results, best_sgd_lr, config.out)
    print(report)
    return report


if __name__ == "__main__":
    main()
