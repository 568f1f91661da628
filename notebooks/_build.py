"""Writes the notebooks of this folder from the cell sources below, executed.

The notebooks are generated so that they are reviewable as code: edit this
file, then run ``python notebooks/_build.py [NAME.ipynb ...]``. It executes
each notebook top to bottom at the ``small`` size on the CPU, in a fresh
temporary folder, and stores the outputs (figures included, so a repository
viewer shows them; stderr log lines are dropped). ``tests/test_notebooks.py``
executes them again the same way, at the size they pick by default on a CPU,
and checks that the committed cells are what this script writes.
"""

from __future__ import annotations

import os
import pathlib
import sys
import tempfile

import nbformat

HERE = pathlib.Path(__file__).resolve().parent

INSTALL = """\
# Install acerjax if this kernel does not have it yet. acerjax installs from a
# clone of its repository: open this notebook from the clone's notebooks/
# folder and this cell installs that checkout (pip install -e ..).
import importlib.util
import pathlib
import subprocess
import sys

if importlib.util.find_spec("acerjax") is None:
    repo = pathlib.Path.cwd().parent
    if not (repo / "pyproject.toml").exists() or not (repo / "acerjax").is_dir():
        raise RuntimeError(
            "acerjax is not installed and this notebook is not in a clone of the "
            "repository: clone it and open the notebook from its notebooks/ folder"
        )
    pip = [sys.executable, "-m", "pip", "install", "-q", "-e", str(repo)]
    subprocess.check_call(pip)
    sys.path.insert(0, str(repo))  # the editable install is seen after a restart
"""

SIZE = """\
# Size of the run. By default the notebook picks one that finishes in minutes
# on the machine it finds: "small" on a CPU, "medium" on a GPU or TPU. For the
# full run, set SIZE = "full" below, or start Jupyter with
# ACERJAX_NOTEBOOK_SIZE=full (see the first cell for what "full" costs).
import os

import jax

SIZES = ("small", "medium", "full")
SIZE = os.environ.get("ACERJAX_NOTEBOOK_SIZE") or (
    "small" if jax.default_backend() == "cpu" else "medium"
)
if SIZE not in SIZES:
    raise ValueError(f"ACERJAX_NOTEBOOK_SIZE must be one of {SIZES}, got {SIZE!r}")


def sized(small, medium, full):
    \"\"\"The value of a setting at this notebook's SIZE.\"\"\"
    return {"small": small, "medium": medium, "full": full}[SIZE]


print(f"size: {SIZE} (JAX backend: {jax.default_backend()})")
"""


def md(text: str):
    return nbformat.v4.new_markdown_cell(text.strip())


def code(text: str):
    return nbformat.v4.new_code_cell(text.strip())


# ---------------------------------------------------------------------------
QUICKSTART = [
    md("""
# acerjax quickstart: the fixed-point learner on the octopus arm

Actor–critic with experience replay whose actor and critic step-sizes are set
on-line by the fixed-point method (Wawrzyński & Tanwani 2013) — there is no
learning rate to tune. This notebook trains 10 seeds of that learner on the
octopus arm as one `jit(vmap(...))` program, plots the average reward and the
efficiency (ratio of runs reaching the goal) with one-sigma bands, shows the
step-sizes the method found, and renders a trained arm reaching for a goal.

**Size.** Opened as it is, the notebook runs at a size that finishes in
minutes on the machine it finds (the size cell below prints which):

- `small` on a CPU: 1 200 environment steps with 5 replay steps each, a few
  minutes at most on a 2-core CPU. It shows the mechanics, not learned behaviour; the
  outputs stored in this notebook are from this size.
- `medium` on a GPU: 30 000 environment steps with the paper's 100 replay
  steps each (a few minutes, estimated from the 8 ms per environment step
  that `docs/RESULTS.md` measured for 50 such learners on an H100; not timed
  as a notebook).
- `full`: the paper's 150 000 steps (240 episodes and more), hours on a CPU.
  Set `SIZE = "full"` in the size cell, or start Jupyter with
  `ACERJAX_NOTEBOOK_SIZE=full`; `experiments/octopus.py --size paper` runs
  the same budget as a checkpointed sweep.
"""),
    code(INSTALL),
    code(SIZE),
    code("""
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Image, display

import acerjax
from acerjax.acer import LinearRamp
from acerjax.analysis import learning_curves

SEEDS = 10
COMP_STEPS = sized(5, 100, 100)  # replay steps per environment step
CHUNK = sized(300, 5_000, 5_000)  # environment steps per jitted call
CHUNKS = sized(4, 6, 30)
config = acerjax.octopus_preset(
    comp_steps=COMP_STEPS,
    buffer_size=sized(2_000, 10_000, 10_000),
    intensity=LinearRamp(min_capacity=sized(100, 1_000, 1_000)),
    max_episodes=sized(100, 400, 400),
)
print(config.env, "| actor", config.actor_hidden, "| critic", config.critic_hidden)
"""),
    md("""
## Train 10 seeds at once

`hparam_grid` builds one batch of hyperparameters (here only the fixed-point
setting, repeated per seed); `jit_batched_init` / `jit_batched_run` are
`jit(vmap(...))` over that batch. Every call advances all learners by `CHUNK`
environment steps; the carry could be checkpointed between calls
(`acerjax.experiment.run_sweep` does that, see `sweeps.ipynb`).
"""),
    code("""
learner = acerjax.make_learner(config)
hparams, names = acerjax.hparam_grid(config.hparams, [], num_seeds=SEEDS)
acerjax.acer.validate_hparams(config, hparams)
keys = jax.random.split(jax.random.key(0), SEEDS)
states = learner.jit_batched_init()(keys, hparams)
run = learner.jit_batched_run(CHUNK)
for chunk in range(CHUNKS):
    states, metrics = run(states, hparams)
    count = np.asarray(metrics["episode/count"])
    print(f"chunk {chunk}: episodes finished per seed {count.tolist()}")
"""),
    md("""
## Average reward and efficiency, one-sigma bands

Every finished episode is a row (setting, seed, episode, return, …);
`acerjax.analysis.learning_curves` averages them over seeds, up to the number
of episodes every seed has finished.
"""),
    code("""
m = jax.tree.map(np.asarray, metrics)
rows = [
    {
        "setting": names[i], "seed": i, "episode": e,
        "return": m["episode/return"][i, e], "length": m["episode/length"][i, e],
        "success": m["episode/success"][i, e],
        "actor_step_size": m["episode/actor_step_size"][i, e],
        "critic_step_size": m["episode/critic_step_size"][i, e],
    }
    for i in range(SEEDS) for e in range(m["episode/count"][i])
]
fp = learning_curves(rows)["fixed_point"]
print(f"{len(fp.episode)} episodes finished by all {fp.seeds} seeds")

fig, (ax_r, ax_e) = plt.subplots(1, 2, figsize=(10, 3.5))
ax_r.plot(fp.episode, fp.return_mean, color="black", label="mean")
ax_r.fill_between(fp.episode, fp.return_mean - fp.return_std,
                  fp.return_mean + fp.return_std, alpha=0.3, label="one sigma")
ax_r.set(xlabel="episode", ylabel="average reward (episode return)")
# Efficiency: the ratio of seeds reaching the goal; its across-seed one-sigma
# spread is that of a 0/1 outcome, sqrt(p (1 - p)).
sigma = np.sqrt(fp.success * (1 - fp.success))
ax_e.plot(fp.episode, fp.success, color="black", label="efficiency")
ax_e.fill_between(fp.episode, np.clip(fp.success - sigma, 0, 1),
                  np.clip(fp.success + sigma, 0, 1), alpha=0.3, label="one sigma")
ax_e.set(xlabel="episode", ylabel="ratio of runs reaching the goal", ylim=(-0.02, 1.02))
for ax in (ax_r, ax_e):
    ax.legend(fontsize=8)
fig.tight_layout()
fig.savefig("quickstart_curves.png", dpi=80)
plt.close(fig)
display(Image(filename="quickstart_curves.png"))
"""),
    md("""
## The estimated step-sizes

Each learner starts at β₀ = 1 (blindly, as in the paper); the fixed-point
method halves β on instability and otherwise adapts it at the end of each
estimation period.
"""),
    code("""
beta_actor = m["train/actor_step_size"]
beta_critic = m["train/critic_step_size"]
for i in range(SEEDS):
    halvings = m["train/actor_halvings"][i], m["train/critic_halvings"][i]
    print(f"seed {i}: actor β = {beta_actor[i]:.3g}  "
          f"critic β = {beta_critic[i]:.3g}  (halvings {halvings[0]} / {halvings[1]})")
print("max step-size:", float(max(beta_actor.max(), beta_critic.max())))
"""),
    md("""
## Render a trained arm reaching a goal

Take seed 0's actor and act greedily (the most probable of the 6 discrete
actions) from a fresh episode; `acerjax.envs.octopus.render.save_gif` draws
the stacked arm states.
"""),
    code("""
from acerjax.envs.octopus import render

env = config.env
params = env.default_params
actor = jax.tree.map(lambda x: x[0], states.agent.actor_params)
T = sized(60, 500, 500)


@jax.jit
def rollout(key):
    obs, state = env.reset(key, params)

    def step(carry, key):
        obs, state = carry
        action = jnp.argmax(learner.networks.actor_apply(actor, obs))
        obs, state, reward, terminated, truncated, info = env.step(
            key, state, action, params)
        return (obs, state), (state.positions, info["success"])

    _, (positions, success) = jax.lax.scan(step, (obs, state), jax.random.split(key, T))
    return state.goal, positions, success


goal, positions, success = rollout(jax.random.key(1))
print("goal reached:", bool(np.asarray(success).any()))
gif = render.save_gif("quickstart_arm.gif", positions, goal, stride=sized(2, 5, 5))
display(Image(filename=gif))
"""),
]

# ---------------------------------------------------------------------------
OPTAX = [
    md("""
# `acerjax.fixed_point`: the fixed-point step-size in your own training loop

`acerjax.fixed_point(alpha0=...)` is an `optax.GradientTransformationExtraArgs`:
SGD whose step-size β is estimated on-line (Wawrzyński & Tanwani 2013,
Algorithm 3). Its one requirement: each update also needs the gradient at the
*anchor* `state.anchor` (θ*) **for the same sample**, passed as the keyword
`grads_at_anchor`. This notebook

1. fits an online linear regression and a small flax classifier next to SGD and
   Adam, reading `state.step_size`,
2. vmaps over seeds and over `alpha0` in one program,
3. checkpoints the optimizer state with orbax,
4. uses the helpers that compute both gradients from one loss function
   (`value_and_grads_at_anchor`, `nnx_value_and_grads_at_anchor`) in the usual
   places: a plain Optax loop, gradient clipping (`chain_at_anchor`),
   `optax.multi_transform` with one fixed point per parameter group,
   `optax.inject_hyperparams` to change α₀ on the fly, flax `nnx.Optimizer`
   and flax linen's `TrainState`.

**Size.** Opened as it is, the notebook picks a size that finishes in
minutes on the machine it finds (the size cell below prints which): `small`
on a CPU (500 online samples, 200 minibatches; the stored outputs are from
this size), `medium` on a GPU, which is already the full size here (5 000
samples, 2 000 minibatches). For the full size on a CPU, set `SIZE = "full"`
in the size cell or start Jupyter with `ACERJAX_NOTEBOOK_SIZE=full`.
"""),
    code(INSTALL),
    code(SIZE),
    code("""
import functools

import flax.linen as nn
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
import optax
from IPython.display import Image, display

import acerjax

STEPS = sized(500, 5_000, 5_000)
"""),
    md("""
## 1a. Online linear regression

One sample per step, from y = x·w + 0.1 noise. The loss is per sample, so
`grads_at_anchor` is just the same `jax.grad` evaluated at `state.anchor`.
For SGD and Adam the extra keyword is accepted and ignored
(`optax.with_extra_args_support`), so the three share one loop.
"""),
    code("""
W_TRUE = jnp.array([1.0, -2.0, 0.5])


def sample(key):
    key_x, key_noise = jax.random.split(key)
    x = jax.random.normal(key_x, (3,))
    return x, x @ W_TRUE + 0.1 * jax.random.normal(key_noise)


def loss(params, x, y):
    return 0.5 * (params["w"] @ x + params["b"] - y) ** 2


def train_regression(opt, key, steps=STEPS):
    params = {"w": jnp.zeros(3), "b": jnp.zeros(())}
    state = opt.init(params)

    def step(carry, key):
        params, state = carry
        x, y = sample(key)
        g = jax.grad(loss)(params, x, y)
        anchor = getattr(state, "anchor", params)  # only the fixed point has one
        g_anchor = jax.grad(loss)(anchor, x, y)    # same sample, at θ*
        updates, state = opt.update(g, state, params, grads_at_anchor=g_anchor)
        params = optax.apply_updates(params, updates)
        error = jnp.sum((params["w"] - W_TRUE) ** 2)
        return (params, state), error

    (params, state), errors = jax.lax.scan(step, (params, state),
                                           jax.random.split(key, steps))
    return params, state, errors


optimizers = {
    "fixed point (no lr)": acerjax.fixed_point(alpha0=0.2),
    "sgd 1e-2": optax.with_extra_args_support(optax.sgd(1e-2)),
    "adam 1e-2": optax.with_extra_args_support(optax.adam(1e-2)),
}
results = {name: jax.jit(functools.partial(train_regression, opt))(jax.random.key(0))
           for name, opt in optimizers.items()}
for name, (params, state, errors) in results.items():
    print(f"{name:20s} ‖w − w*‖² = {float(errors[-1]):.2e}")
fp_state = results["fixed point (no lr)"][1]
print("fixed-point β =", float(fp_state.step_size),
      "| halvings:", int(fp_state.num_halvings),
      "| periods:", int(fp_state.num_periods))

fig, ax = plt.subplots(figsize=(6, 3.5))
for name, (_, _, errors) in results.items():
    ax.semilogy(errors, label=name)
ax.set(xlabel="step", ylabel="‖w − w*‖²")
ax.legend(fontsize=8)
fig.savefig("regression.png", dpi=80)
plt.close(fig)
display(Image(filename="regression.png"))
"""),
    md("""
## 1b. A small flax classifier

Two noisy interleaved half-moons, minibatches of 16 drawn on-line. The loss is
the minibatch mean, so `grads_at_anchor` is the gradient of that same
minibatch at the anchor.
"""),
    code("""
class MLP(nn.Module):
    @nn.compact
    def __call__(self, x):
        x = nn.tanh(nn.Dense(32)(x))
        return nn.Dense(2)(x)


model = MLP()


def moons(key, n):
    key_label, key_angle, key_noise = jax.random.split(key, 3)
    label = jax.random.bernoulli(key_label, 0.5, (n,)).astype(jnp.int32)
    angle = jax.random.uniform(key_angle, (n,), maxval=jnp.pi)
    x = jnp.stack([jnp.cos(angle), jnp.sin(angle)], -1)
    x = jnp.where(label[:, None] == 1, jnp.array([1.0, 0.5]) - x, x)
    return x + 0.1 * jax.random.normal(key_noise, x.shape), label


def xent(params, x, label):
    logits = model.apply(params, x)
    return optax.softmax_cross_entropy_with_integer_labels(logits, label).mean()


x_test, label_test = moons(jax.random.key(99), 1_000)


def train_classifier(opt, key, steps=STEPS):
    key_init, key_data = jax.random.split(key)
    params = model.init(key_init, jnp.zeros((1, 2)))
    state = opt.init(params)

    def step(carry, key):
        params, state = carry
        x, label = moons(key, 16)
        g = jax.grad(xent)(params, x, label)
        g_anchor = jax.grad(xent)(getattr(state, "anchor", params), x, label)
        updates, state = opt.update(g, state, params, grads_at_anchor=g_anchor)
        return (optax.apply_updates(params, updates), state), None

    (params, state), _ = jax.lax.scan(step, (params, state),
                                      jax.random.split(key_data, steps))
    accuracy = jnp.mean(jnp.argmax(model.apply(params, x_test), -1) == label_test)
    return params, state, accuracy


for name, opt in {
    "fixed point (no lr)": acerjax.fixed_point(alpha0=0.2),
    "sgd 1e-1": optax.with_extra_args_support(optax.sgd(1e-1)),
    "adam 1e-2": optax.with_extra_args_support(optax.adam(1e-2)),
}.items():
    params, state, accuracy = jax.jit(functools.partial(train_classifier, opt))(
        jax.random.key(1))
    extra = f"  β = {float(state.step_size):.3g}" if hasattr(state, "step_size") else ""
    print(f"{name:20s} test accuracy {float(accuracy):.3f}{extra}")
"""),
    md("""
## 2. vmap over seeds and `alpha0`

The numeric keywords of `fixed_point` may be (traced) arrays, so one jitted
program trains a grid of seeds × `alpha0`.
"""),
    code("""
alpha0s = jnp.array([0.05, 0.2, 0.8])
seeds = jax.random.split(jax.random.key(2), 4)


def run_one(key, alpha0):
    _, state, errors = train_regression(acerjax.fixed_point(alpha0=alpha0), key)
    return state.step_size, errors[-1]


grid = jax.jit(jax.vmap(jax.vmap(run_one, in_axes=(None, 0)), in_axes=(0, None)))
step_sizes, final_errors = grid(seeds, alpha0s)   # [seeds, alpha0s]
print("β (rows: seeds, columns: alpha0 =", alpha0s.tolist(), ")")
print(np.asarray(step_sizes).round(4))
print("final ‖w − w*‖²:")
print(np.asarray(final_errors))
"""),
    md("""
## 3. Checkpoint the optimizer state with orbax

`FixedPointState` is a NamedTuple of arrays (and the parameter pytree for the
anchor and the sums), so orbax saves and restores it like any pytree; the
restored run continues exactly.
"""),
    code("""
import orbax.checkpoint as ocp

params, state, _ = train_regression(acerjax.fixed_point(), jax.random.key(3))
path = pathlib.Path("fixed_point_ckpt").resolve()
checkpointer = ocp.StandardCheckpointer()
checkpointer.save(path / "opt_state", state, force=True)
checkpointer.wait_until_finished()
restored = checkpointer.restore(path / "opt_state", state)
same = jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), state, restored)
print(type(restored).__name__, "restored bit for bit:", all(jax.tree.leaves(same)))
print("restored β =", float(restored.step_size))
"""),
    md("""
## 4. Both gradients from one loss function

`acerjax.optim.value_and_grads_at_anchor(loss_fn, params, opt_state, *batch)`
returns the loss at θ and the gradients at θ and at the anchor θ*, finding the
anchor inside whatever state holds it (`optax.chain`, `inject_hyperparams`,
`multi_transform`). A plain loop on a minibatch regression; a factory makes
one jitted step per optimizer:
"""),
    code("""
from acerjax.optim import (
    chain_at_anchor,
    fixed_point_states,
    nnx_value_and_grads_at_anchor,
    value_and_grads_at_anchor,
)

BATCHES = sized(200, 2_000, 2_000)


def mse(params, x, y):
    pred = jnp.tanh(x @ params["w1"]) @ params["w2"]
    return jnp.mean((pred - y) ** 2)


def batches(n, key=jax.random.key(4)):
    for k in jax.random.split(key, n):
        x = jax.random.normal(k, (32, 3))
        yield x, jnp.sin(2 * x[:, :1]) + x[:, 1:2]


init_params = {"w1": jax.random.normal(jax.random.key(5), (3, 16)),
               "w2": jnp.zeros((16, 1))}


def make_train_step(opt):
    @jax.jit
    def train_step(params, opt_state, x, y):
        loss, g, g_anchor = value_and_grads_at_anchor(mse, params, opt_state, x, y)
        updates, opt_state = opt.update(g, opt_state, params,
                                        grads_at_anchor=g_anchor)
        return optax.apply_updates(params, updates), opt_state, loss

    return train_step


def train(opt, n=BATCHES):
    params, opt_state = init_params, opt.init(init_params)
    train_step = make_train_step(opt)
    for x, y in batches(n):
        params, opt_state, loss = train_step(params, opt_state, x, y)
    return params, opt_state, float(loss)


_, opt_state, loss = train(acerjax.fixed_point())
print(f"plain loop: loss {loss:.4f}, β = {float(opt_state.step_size):.4f}")
"""),
    md("""
### Gradient clipping: `chain_at_anchor`, not `optax.chain`

`optax.chain` hands every transform the same extra arguments: in
`optax.chain(optax.clip_by_global_norm(c), fixed_point())` the clip changes
g(θ, ξ) but `fixed_point` gets the unclipped g(θ*, ξ). While the clip is
active the two sums disagree and the instability test halves β over and over.
`chain_at_anchor` applies the transforms before the last to both gradients.
"""),
    code("""
clip = optax.clip_by_global_norm(0.5)   # active on most of these batches
for name, opt in {
    "optax.chain": optax.chain(clip, acerjax.fixed_point()),
    "chain_at_anchor": chain_at_anchor(clip, acerjax.fixed_point()),
}.items():
    _, opt_state, loss = train(opt)
    fp = opt_state[1]   # both states are chain's tuple
    print(f"{name} β = {float(fp.step_size):.3g} | halvings"
          f" {int(fp.num_halvings)} | loss {loss:.4f}")
"""),
    md("""
### One fixed point per parameter group: `optax.multi_transform`

The paper trains actor and critic with one fixed-point module each (α₀ = 0.2
and 0.3). With `multi_transform` each group's state holds its own anchor; the
helper evaluates the gradient at the joint anchor (θ*_actor, θ*_critic).
"""),
    code("""
groups = {"w1": "actor", "w2": "critic"}
opt = optax.multi_transform(
    {"actor": acerjax.fixed_point(alpha0=0.2),
     "critic": acerjax.fixed_point(alpha0=0.3)}, groups)
_, opt_state, loss = train(opt)
for path, fp in fixed_point_states(opt_state):
    print(f"{path}: β = {float(fp.step_size):.4f}")
print(f"multi_transform loss {loss:.4f}")
"""),
    md("""
### Reading and changing α₀ on the fly: `optax.inject_hyperparams`

The numeric hyperparameters move into the state (`opt_state.hyperparams`);
the option strings stay static.
"""),
    code("""
opt = optax.inject_hyperparams(
    acerjax.fixed_point, static_args=("scaling", "hbar_floor", "increment")
)(alpha0=0.2)
params, opt_state = init_params, opt.init(init_params)
train_step = make_train_step(opt)
betas = []
for i, (x, y) in enumerate(batches(BATCHES)):
    if i == BATCHES // 2:
        opt_state.hyperparams["alpha0"] = jnp.asarray(0.6)   # larger β from here
    params, opt_state, loss = train_step(params, opt_state, x, y)
    betas.append(float(opt_state.inner_state.step_size))
print("alpha0 now", float(opt_state.hyperparams["alpha0"]),
      f"| β before the change {betas[BATCHES // 2 - 1]:.4f},"
      f" at the end {betas[-1]:.4f}")
"""),
    md("""
### flax `nnx.Optimizer`

`nnx_value_and_grads_at_anchor(loss_fn, model, optimizer, *batch)` is the same
for an `nnx` model; `optimizer.update(model, grads, grads_at_anchor=...)` hands
the extra keyword to the transform. Both points see the same dropout keys.
"""),
    code("""
from flax import nnx


class Net(nnx.Module):
    def __init__(self, rngs):
        self.hidden = nnx.Linear(3, 16, rngs=rngs)
        self.drop = nnx.Dropout(0.1, rngs=rngs)
        self.out = nnx.Linear(16, 1, rngs=rngs)

    def __call__(self, x):
        return self.out(self.drop(jnp.tanh(self.hidden(x))))


def net_loss(model, x, y):
    return jnp.mean((model(x) - y) ** 2)


net = Net(nnx.Rngs(0))
optimizer = nnx.Optimizer(net, acerjax.fixed_point(), wrt=nnx.Param)


@nnx.jit
def nnx_step(net, optimizer, x, y):
    loss, g, g_anchor = nnx_value_and_grads_at_anchor(net_loss, net, optimizer,
                                                      x, y)
    optimizer.update(net, g, grads_at_anchor=g_anchor)
    return loss


for x, y in batches(BATCHES):
    loss = nnx_step(net, optimizer, x, y)
beta = float(optimizer.opt_state.step_size[...])
print(f"nnx β = {beta:.4f} | loss {float(loss):.4f}")
"""),
    md("""
### flax linen `TrainState`

`TrainState.apply_gradients` calls `tx.update` without extra arguments; a
subclass passes the anchor's gradient on.
"""),
    code("""
from flax.training import train_state


class FixedPointTrainState(train_state.TrainState):
    def apply_gradients(self, *, grads, grads_at_anchor, **kwargs):
        updates, opt_state = self.tx.update(
            grads, self.opt_state, self.params, grads_at_anchor=grads_at_anchor)
        return self.replace(step=self.step + 1,
                            params=optax.apply_updates(self.params, updates),
                            opt_state=opt_state, **kwargs)


ts = FixedPointTrainState.create(
    apply_fn=model.apply,
    params=model.init(jax.random.key(6), jnp.zeros((1, 2))),   # the MLP of 1b
    tx=acerjax.fixed_point(),
)


@jax.jit
def linen_step(ts, x, label):
    def loss_fn(params, x, label):
        logits = ts.apply_fn(params, x)
        return optax.softmax_cross_entropy_with_integer_labels(logits, label).mean()

    loss, g, g_anchor = value_and_grads_at_anchor(loss_fn, ts.params, ts.opt_state,
                                                  x, label)
    return ts.apply_gradients(grads=g, grads_at_anchor=g_anchor), loss


for key in jax.random.split(jax.random.key(7), STEPS):
    ts, loss = linen_step(ts, *moons(key, 16))
accuracy = jnp.mean(jnp.argmax(ts.apply_fn(ts.params, x_test), -1) == label_test)
print(f"linen TrainState: step {int(ts.step)}, β = {float(ts.opt_state.step_size):.4f},"
      f" moons accuracy {float(accuracy):.3f}")
"""),
]

# ---------------------------------------------------------------------------
SWEEPS = [
    md("""
# Sweeps: seeds × constant step-sizes × fixed point, checkpointed and resumed

`acerjax.experiment.run_sweep` runs a `SweepSpec` — the fixed-point setting
and a grid of constant step-sizes, `seeds` runs each — as one vmapped batch of
learners advanced by jitted chunks. After every chunk the whole carry is
checkpointed (orbax, atomically) and the finished episodes are appended to
`<out>/<name>_curves.csv`; calling it again resumes from the last checkpoint.

The last sections load the octopus and half-cheetah results from
`docs/results/` and draw the paper-style figures.

**Size.** Opened as it is, the notebook picks a size that finishes in
minutes on the machine it finds (the size cell below prints which): `small`
on a CPU (2 seeds of the fixed point and one constant, 5 replay steps per
environment step, 500 then 1 000 steps; the stored outputs are from this
size), `medium` on a GPU, which is already the full size here (10 seeds × the
fixed point and four constants, the paper's 100 replay steps, 10 000 then
20 000 steps: a few minutes, estimated from the 8 ms per environment step
that `docs/RESULTS.md` measured for these 50 learners on an H100; not timed as
a notebook). For the full size on a CPU, set `SIZE = "full"` in the size
cell or start Jupyter with `ACERJAX_NOTEBOOK_SIZE=full`. The paper-size
sweep itself (240 episodes) is `experiments/octopus.py --size paper`.
"""),
    code(INSTALL),
    code(SIZE),
    code("""
import pathlib

import numpy as np
from IPython.display import Image, display

import acerjax
from acerjax.acer import LinearRamp
from acerjax.analysis import learning_curves, plot_sweep, read_curves_csv
from acerjax.experiment.sweep import SweepSpec, run_sweep

OUT = pathlib.Path("sweep_out")
config = acerjax.octopus_preset(
    comp_steps=sized(5, 100, 100),
    buffer_size=sized(2_000, 10_000, 10_000),
    intensity=LinearRamp(min_capacity=sized(100, 1_000, 1_000)),
    max_episodes=sized(100, 400, 400),
)
CHUNK = sized(250, 5_000, 5_000)
PAPER_CONSTANTS = (1e-1, 1e-2, 1e-3, 1e-4)


def spec(env_steps):
    return SweepSpec(
        name="octopus",
        config=config,
        constants=sized((1e-2,), PAPER_CONSTANTS, PAPER_CONSTANTS),
        include_fixed_point=True,
        seeds=sized(2, 10, 10),
        episodes=sized(20, 240, 240),
        env_steps=env_steps,
        chunk_steps=CHUNK,
    )
"""),
    md("""
## A first, short run

This call stops after `env_steps` steps — before the learners finish their
episodes — as an interrupted run would.
"""),
    code("""
first = run_sweep(spec(env_steps=2 * CHUNK), OUT, progress=False)
print("settings:", sorted(set(first.names)), "| learners:", len(first.names))
print("chunks run:", first.chunks_run, "| resumed from:", first.resumed_from)
checkpoints = OUT / "checkpoints" / "octopus"
print("checkpoints:", sorted(p.name for p in checkpoints.iterdir()))
"""),
    md("""
## Resume with a larger budget

The checkpoint records the sweep's fingerprint (settings, seeds, episodes,
chunk size, learner config); a spec with another fingerprint is refused. The
step budget `env_steps` is not part of it, so the same sweep with a larger
budget restores the last checkpoint and runs only the new chunks. The CSV
holds each episode once.
"""),
    code("""
second = run_sweep(spec(env_steps=4 * CHUNK), OUT, progress=False)
print("chunks run:", second.chunks_run, "| resumed from chunk:", second.resumed_from)
rows = read_curves_csv(second.csv_path)
keys = [(r["setting"], r["seed"], r["episode"]) for r in rows]
print(len(rows), "episode rows, duplicates:", len(keys) - len(set(keys)))
curves = learning_curves(rows)
for name, c in curves.items():
    print(f"{name:12s} {len(c.episode)} episodes by all seeds, "
          f"last actor β (geometric mean) {c.actor_step_size[-1]:.3g}")
for path in second.figures:
    print(path.name)
display(Image(filename=str(second.figures[0])))
"""),
    md("""
## Octopus arm at paper size (paper Figs. 5–9)

`docs/results/octopus_curves.csv` is the full sweep: 10 seeds × (fixed point,
β = 10⁻¹…10⁻⁴), 240 episodes, run on an H100 with `scripts/gpu_sweep.sh octopus`
(`docs/RESULTS.md` has the device, date and wall-clock). The cell below
checks the paper's central claim stage by stage: for each block of 60
episodes, the fixed point's mean return against every constant, with the
spread across the 10 runs.
"""),
    code("""
from acerjax.analysis.claims import (
    compare_to_constants, diverged_settings, equal_stages, stage_stats)

results = pathlib.Path(acerjax.__file__).resolve().parents[1] / "docs" / "results"
octopus_rows = read_curves_csv(results / "octopus_curves.csv")
diverged = diverged_settings(results / "octopus_summary.json")
stats = stage_stats(octopus_rows, equal_stages(240, 4))
for c in compare_to_constants(stats, diverged=diverged):
    print(f"fixed point vs {c.constant:12s} episodes {c.start:3d}-{c.stop - 1:3d}: "
          f"{c.verdict:8s} (Δ return {c.advantage:7.1f}, "
          f"Welch p {c.p:.3f}, {c.runs} / {c.runs_constant} seeds)")
octopus = learning_curves(octopus_rows, smooth=10)
paths = plot_sweep(octopus, "octopus_paper_figures", prefix="octopus",
                   diverged=diverged)
for path in paths[:2]:
    display(Image(filename=str(path)))
"""),
    md("""
## Half-cheetah results (paper Figs. 11–13)

`experiments/cheetah.py --size paper --out docs/results` writes
`docs/results/cheetah_curves.csv` (10 seeds × 6 settings, 10⁶ steps each).
Until that full GPU run has been made, the repository holds the small CPU
run of `python experiments/cheetah.py --out docs/results/small_cpu` (2 seeds
× fixed point and β = 10⁻⁵, 20 episodes of 1000 steps): the cell below draws
the paper-style figures from the full run if it is there, else from the small
run, and says which one it shows. Twenty episodes are the very start of the
paper's Figs. 11–13 (they span 10³ episodes), so read these curves as a
check of the pipeline, not of the paper's claims.
"""),
    code("""
candidates = [
    (results / "cheetah_curves.csv", "full GPU run"),
    (results / "small_cpu" / "cheetah_curves.csv",
     "small CPU run, 2 seeds × 20 episodes"),
]
cheetah_csv, label = next((p, what) for p, what in candidates if p.exists())
print(f"half-cheetah results: {cheetah_csv.relative_to(results.parent)} ({label})")
cheetah = learning_curves(read_curves_csv(cheetah_csv), smooth=5)
for name, c in cheetah.items():
    last = c.return_mean[-1]
    print(f"{name:12s} {len(c.episode)} episodes, last mean return {last:.1f}")
figures = plot_sweep(cheetah, "cheetah_figures", prefix="cheetah",
                     with_success=False)
for path in figures:
    display(Image(filename=str(path)))
"""),
]

NOTEBOOKS = {
    "quickstart.ipynb": QUICKSTART,
    "fixed_point_optax.ipynb": OPTAX,
    "sweeps.ipynb": SWEEPS,
}


def build(name: str) -> nbformat.NotebookNode:
    """The notebook ``name`` (outputs stripped)."""
    nb = nbformat.v4.new_notebook()
    nb.metadata = {
        "kernelspec": {"name": "python3", "display_name": "Python 3"},
        "language_info": {"name": "python"},
    }
    nb.cells = NOTEBOOKS[name]
    for i, cell in enumerate(nb.cells):
        cell.id = f"{pathlib.Path(name).stem}-{i}"  # stable ids: stable diffs
    return nb


def execute(
    nb: nbformat.NotebookNode, workdir: pathlib.Path, timeout: int = 600
) -> nbformat.NotebookNode:
    """Runs ``nb`` in place in ``workdir`` with this interpreter's kernel.

    The kernel inherits this process's environment: ``JAX_PLATFORMS=cpu`` and
    no ``ACERJAX_NOTEBOOK_SIZE`` give the size a notebook picks on a CPU.
    """
    from nbclient import NotebookClient

    NotebookClient(
        nb,
        # jupyter_client starts a spec whose argv[0] is "python" with
        # sys.executable, i.e. this interpreter and its packages.
        kernel_name="python3",
        timeout=timeout,
        record_timing=False,  # no timestamps in the stored cells
        resources={"metadata": {"path": str(workdir)}},
    ).execute()
    return nb


def drop_stderr(nb: nbformat.NotebookNode) -> nbformat.NotebookNode:
    """``nb`` without stderr streams (library log lines, machine paths)."""
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs = [
                out
                for out in cell.outputs
                if not (out.output_type == "stream" and out.get("name") == "stderr")
            ]
    return nb


def main(names: list[str]) -> None:
    os.environ["JAX_PLATFORMS"] = "cpu"
    os.environ.pop("ACERJAX_NOTEBOOK_SIZE", None)
    for name in names or NOTEBOOKS:
        with tempfile.TemporaryDirectory() as workdir:
            nb = execute(build(name), pathlib.Path(workdir))
        nbformat.write(drop_stderr(nb), HERE / name)
        print("wrote", name)


if __name__ == "__main__":
    main(sys.argv[1:])  # the notebooks named, or all
