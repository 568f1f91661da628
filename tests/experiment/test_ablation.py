"""Ablation grids: parsing, grouping into programs, and the learner axis.

The learner-axis test runs one vmapped batch of several arms (numeric
fixed-point options, α₀, a constant step-size) and each arm alone: every
learner of the batch must end where its own run ends.
"""

import dataclasses
import json
import pathlib
import sys
import tomllib

import jax
import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "acer"))
from acer_toy_setup import toy_config  # noqa: E402

from acerjax.acer import LinearRamp, make_learner  # noqa: E402
from acerjax.experiment.ablation import (  # noqa: E402
    Arm,
    apply_arm,
    axis_arms,
    learner_batch,
    load_grid,
    parse_grid,
    programs,
)
from acerjax.experiment.sweep import SweepSpec, build_batch  # noqa: E402

STEPS = 80
GRID_TOML = """
seeds = 3

[[axis]]
question = "settings"
key = "constant"
values = ["fixed_point", 0.01]
seeds = 4

[[axis]]
key = "actor_fixed_point.alpha0"
values = [0.05, 0.4]

[[arm]]
name = "decay"
question = "scaling"
set = { "fixed_point.scaling" = "decay", "fixed_point.k0" = 1 }
seeds = 2
"""


@pytest.fixture(scope="module")
def config():
    return toy_config(True, comp_steps=2, buffer_size=64, max_episodes=20)


def test_a_toml_and_a_json_grid_give_the_same_arms(tmp_path):
    (tmp_path / "g.toml").write_text(GRID_TOML)
    (tmp_path / "g.json").write_text(json.dumps(tomllib.loads(GRID_TOML)))
    arms = load_grid(tmp_path / "g.toml")
    assert arms == load_grid(tmp_path / "g.json")
    assert [(a.name, a.seeds, a.question) for a in arms] == [
        ("fixed_point", 4, "settings"),
        ("const_1e-02", 4, "settings"),
        ("actor.alpha0=0.05", 3, "actor_fixed_point.alpha0"),
        ("actor.alpha0=0.4", 3, "actor_fixed_point.alpha0"),
        ("decay", 2, "scaling"),
    ]
    assert arms[4].overrides == (
        ("fixed_point.scaling", "decay"),
        ("fixed_point.k0", 1),
    )
    # The default seeds of entries naming none: the file's, else the caller's.
    no_seeds = {"axis": [{"key": "fixed_point.k0", "values": [0]}]}
    assert parse_grid(no_seeds, seeds=30)[0].seeds == 30
    assert parse_grid({**no_seeds, "seeds": 5}, seeds=30)[0].seeds == 5


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({}, "nothing to run"),
        ({"arms": []}, "unknown entries ['arms']"),
        ({"axis": [{"key": "gama", "values": [0.9]}]}, "'gama=0.9': gama: unknown key"),
        (
            {"axis": [{"key": "fixed_point.k00", "values": [1]}]},
            "unknown fixed-point field 'k00'",
        ),
        ({"axis": [{"key": "gamma", "values": ["a"]}]}, "gamma must be a number"),
        ({"axis": [{"key": "constant", "values": [-1.0]}]}, "constant must be"),
        ({"axis": [{"key": "replay_impl", "values": ["cuda"]}]}, "one of ('auto',"),
        ({"axis": [{"key": "gamma"}]}, "needs a key and a non-empty values"),
        ({"arm": [{"set": {"gamma": 0.9}}]}, "arm 0 needs a name"),
        ({"arm": [{"name": "x", "sets": {}}]}, "unknown fields ['sets']"),
        ({"seeds": 0, "arm": [{"name": "x"}]}, "seeds must be an int >= 1"),
    ],
)
def test_a_bad_grid_is_refused_naming_the_entry(data, message):
    with pytest.raises(ValueError) as err:
        parse_grid(data)
    assert message in str(err.value)


def test_only_the_replay_impl_splits_the_grid_into_programs(config):
    arms = parse_grid(tomllib.loads(GRID_TOML))
    arms += axis_arms("replay_impl", ["pallas"], seeds=2)
    got = programs(config, arms)
    names = ["fixed_point", "const_1e-02", "actor.alpha0=0.05", "actor.alpha0=0.4"]
    assert [(p.tag, [a.name for a in p.arms], p.learners) for p in got] == [
        ("", [*names, "decay"], 16),  # an option is a per-learner leaf
        ("replay_impl-pallas", ["replay_impl=pallas"], 2),
    ]
    assert got[0].config is config
    assert got[1].config.replay_impl == "pallas"
    assert got[1].sweep_name("study") == "study-replay_impl-pallas"
    with pytest.raises(ValueError, match="arm names repeat"):
        programs(config, [Arm("a"), Arm("a")])
    # A one-sided option goes with either replay.
    one_sided = Arm(
        "x", (("actor_fixed_point.scaling", "decay"), ("replay_impl", "pallas"))
    )
    (program,) = programs(config, [one_sided])
    assert program.config.replay_impl == "pallas"
    assert program.config.hparams == config.hparams  # options stay per learner


def test_learner_batch_holds_each_arms_leaves(config):
    arms = [
        Arm("k0=0", (("fixed_point.k0", 0),), seeds=2),
        Arm("critic", (("critic_fixed_point.alpha0", 0.8),), seeds=1),
        Arm("const", (("constant", 0.01),), seeds=1),
    ]
    hp, names, seed_of = learner_batch(config, arms)
    assert names == ["k0=0", "k0=0", "critic", "const"]
    assert seed_of == [0, 1, 0, 0]
    np.testing.assert_array_equal(hp.actor_fixed_point.k0, [0, 0, 3, 3])
    np.testing.assert_array_equal(hp.critic_fixed_point.k0, [0, 0, 3, 3])
    np.testing.assert_allclose(hp.critic_fixed_point.alpha0, [0.3, 0.3, 0.8, 0.3])
    np.testing.assert_array_equal(hp.use_fixed_point, [True, True, True, False])
    np.testing.assert_allclose(hp.actor_step_size[3], 0.01)
    with pytest.raises(ValueError, match="changes the program"):
        learner_batch(config, [Arm("x", (("replay_impl", "pallas"),))])
    # Options are codes per learner and per network (max 0, decay 1, ...).
    mixed = [
        Arm("decay", (("fixed_point.scaling", "decay"),), seeds=1),
        Arm("exp", (("critic_fixed_point.increment", "exp"),), seeds=2),
    ]
    hp, _, _ = learner_batch(config, mixed)
    np.testing.assert_array_equal(hp.actor_fixed_point.scaling, [1, 0, 0])
    np.testing.assert_array_equal(hp.critic_fixed_point.scaling, [1, 0, 0])
    np.testing.assert_array_equal(hp.critic_fixed_point.increment, [0, 1, 1])
    np.testing.assert_array_equal(hp.actor_fixed_point.increment, [0, 0, 0])
    _, one = apply_arm(config, arms[1])
    assert float(one.critic_fixed_point.alpha0) == 0.8
    assert float(one.actor_fixed_point.alpha0) == 0.2


def test_a_sweep_refuses_static_arms_and_names_of_its_paper_grid(config):
    static = (Arm("d", (("replay_impl", "pallas"),)),)
    with pytest.raises(ValueError, match="changes the program"):
        SweepSpec("t", config, (), episodes=None, arms=static)
    with pytest.raises(
        ValueError, match=r"repeat settings of the paper grid: \['fixed_point'\]"
    ):
        SweepSpec("t", config, (), episodes=None, arms=(Arm("fixed_point"),))
    # Arms alone (no paper grid) are a sweep.
    SweepSpec("t", config, (), False, episodes=None, arms=(Arm("x"),))


def _host(state):
    """The carry as NumPy arrays (typed keys as their key data)."""

    def host(x):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x = jax.random.key_data(x)
        return np.asarray(x)

    return jax.tree.map(host, state)


def test_the_learner_axis_equals_separate_runs_of_each_arm(config):
    """One batch of the paper grid and three arms against each setting alone.

    Seed k of every setting starts from the same key in both (common random
    numbers), so each learner of the batch must reproduce its own run: every
    leaf of the carry (parameters, fixed-point states, database, episode
    table, keys) after ``STEPS`` environment steps, bit for bit. A setting
    alone is a sweep of that setting with 8 seeds: the batch's size, so one
    program serves both.
    """
    arms = (
        Arm("k0=0", (("fixed_point.k0", 0), ("fixed_point.kappa0", 0.25)), seeds=2),
        Arm("alpha0", (("actor_fixed_point.alpha0", 0.8),), seeds=1),
        Arm("n_min=4", (("fixed_point.n_min", 4),), seeds=1),
    )
    # Replay from the 10th step on, so the options act within the run.
    config = config.replace(intensity=LinearRamp(min_capacity=10))
    learner = make_learner(config)
    init = jax.jit(jax.vmap(learner.init))
    run = learner.jit_batched_run(STEPS)

    def final(spec):
        batch = build_batch(spec, jax.devices()[:1])
        state, _ = run(init(batch.keys, batch.hparams), batch.hparams)
        return batch, _host(state)

    spec = SweepSpec("t", config, (1e-2,), seeds=2, episodes=None, arms=arms)
    batch, together = final(spec)
    assert batch.names == ["fixed_point"] * 2 + ["const_1e-02"] * 2 + [
        "k0=0",
        "k0=0",
        "alpha0",
        "n_min=4",
    ]
    assert batch.seed_of == [0, 1, 0, 1, 0, 1, 0, 0]
    alone_arms = (
        Arm("fixed_point"),
        Arm("const_1e-02", (("constant", 1e-2),)),
        *arms,
    )
    rows = []  # learner i of the batch: (its setting alone, its seed)
    for arm in alone_arms:
        arm = dataclasses.replace(arm, seeds=8)
        _, alone = final(SweepSpec("t", config, (), False, 8, None, arms=(arm,)))
        rows += [(alone, k) for k in range(sum(n == arm.name for n in batch.names))]
    flat_together = jax.tree_util.tree_flatten_with_path(together)[0]
    for i, (alone, k) in enumerate(rows):
        for (path, got), want in zip(
            flat_together, jax.tree.leaves(alone), strict=True
        ):
            np.testing.assert_array_equal(
                got[i], want[k], err_msg=f"{batch.names[i]}{jax.tree_util.keystr(path)}"
            )
    # The settings did act: seed 0 of each fixed-point setting ends apart.
    beta = together.agent.actor_opt.step_size
    seed0 = [beta[i] for i in (0, 4, 6, 7)]  # fixed_point, k0=0, alpha0, n_min=4
    assert len(set(seed0)) == 4, seed0


def _octopus_script():
    import importlib.util

    path = pathlib.Path(__file__).resolve().parents[2] / "experiments" / "octopus.py"
    spec = importlib.util.spec_from_file_location("octopus_script_grid", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.SCRIPT


def test_the_cli_takes_a_grid_file_with_seeds_from_the_flags(tmp_path, capsys):
    script = _octopus_script()
    grid = tmp_path / "alpha0.toml"
    grid.write_text(
        '[[axis]]\nkey = "actor_fixed_point.alpha0"\nvalues = [0.05, 0.8]\n'
        '[[arm]]\nname = "k0=5"\nset = { "fixed_point.k0" = 5 }\nseeds = 2\n'
    )
    _, plain, _ = script.parse(["--seeds", "3"])
    _, spec, _ = script.parse(["--seeds", "3", "--grid", str(grid)])
    assert [(a.name, a.seeds) for a in spec.arms] == [
        ("actor.alpha0=0.05", 3),
        ("actor.alpha0=0.8", 3),
        ("k0=5", 2),
    ]
    # The script's own grid stays.
    assert spec.seeds == 3 and spec.constants == plain.constants
    # Another replay is another program: the plain CLI refuses it.
    grid.write_text('[[axis]]\nkey = "replay_impl"\nvalues = ["xla"]\n')
    with pytest.raises(SystemExit):
        script.parse(["--grid", str(grid)])
    err = capsys.readouterr().err
    assert "argument --grid: arms ['replay_impl=xla'] change replay_impl" in err
    with pytest.raises(SystemExit):
        script.parse(["--grid", str(tmp_path / "missing.toml")])
    assert "argument --grid:" in capsys.readouterr().err


def test_a_sweep_of_arms_stopped_at_its_deadline_resumes_to_the_same_log(
    config, tmp_path
):
    """``deadline`` ends a call after its first chunk; the rerun resumes from
    the checkpoint (written under the arms' description) and logs what an
    uninterrupted run logs, row for row."""
    from acerjax.experiment import CheckpointError
    from acerjax.experiment.sweep import run_sweep

    arms = (
        Arm("k0=0", (("fixed_point.k0", 0),), seeds=2),
        Arm("const", (("constant", 1e-2),), seeds=1),
    )
    spec = SweepSpec(
        "arms", config, (), False, 2, 3, env_steps=300, chunk_steps=100, arms=arms
    )
    whole = run_sweep(spec, tmp_path / "whole", progress=False, smooth=1)
    cut = run_sweep(spec, tmp_path / "cut", progress=False, smooth=1, deadline=0.0)
    assert cut.chunks_run == 1 and whole.chunks_run > 1
    again = run_sweep(spec, tmp_path / "cut", progress=False, smooth=1)
    assert again.resumed_from == 0
    assert again.csv_path.read_text() == whole.csv_path.read_text()
    with pytest.raises(CheckpointError, match="arms"):  # other arms: refused by name
        other = dataclasses.replace(spec, arms=arms[:1])
        run_sweep(other, tmp_path / "cut", progress=False, smooth=1)
