"""Ablation grids: many settings on the learner axis, grouped into few programs.

An ablation grid is a list of *arms*: each arm is one setting (a set of
overrides of the base :class:`~acerjax.acer.AcerHParams` and config) run with
``seeds`` seeds. Overrides of hyperparameters (the fixed point's α₀, k₀,
κ₀, n_min and its reconstructed options ``scaling``, ``hbar_floor``,
``increment``; constant step-sizes, γ, …) differ per learner, so any number
of such arms share one ``jit(vmap(...))`` program (an option is a
per-learner code, :class:`~acerjax.optim.FixedPointHyperParams`). Only the
config's ``replay_impl`` changes the program: :func:`programs` groups the
arms by it, one program per implementation, each run as one sweep.

Keys of an override:

* a leaf of ``AcerHParams`` (``gamma``, ``use_fixed_point``,
  ``actor_step_size``, …);
* ``actor_fixed_point.<field>``, ``critic_fixed_point.<field>``, or
  ``fixed_point.<field>`` for both modules, a field of
  :class:`~acerjax.optim.FixedPointHyperParams`;
* ``constant``: ``"fixed_point"`` (the fixed-point learner) or a constant
  step-size β (actor = critic = β, Algorithm 2), as in
  :func:`~acerjax.acer.hparam_grid`;
* ``replay_impl``: ``"auto"``, ``"xla"`` or ``"pallas"`` (a config field).

A grid file (TOML or JSON, :func:`load_grid`) names arms one by one
(``[[arm]]``: ``name`` and a ``set`` table) or one factor at a time
(``[[axis]]``: ``key`` and ``values``, an arm per value on top of the base)::

    seeds = 10                        # default seeds of an entry

    [[axis]]
    question = "settings"
    key = "constant"
    values = ["fixed_point", 0.1, 0.01, 0.001, 0.0001]
    seeds = 30

    [[axis]]
    key = "actor_fixed_point.alpha0"
    values = [0.05, 0.1, 0.4, 0.8]

    [[arm]]
    name = "scaling=decay"
    set = { "fixed_point.scaling" = "decay" }
    seeds = 20

Learner ``k`` of every arm starts from the same key (seed ``k``), as the
paper grid's settings do (common random numbers).
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from acerjax.acer.config import AcerConfig, AcerHParams, check_int
from acerjax.acer.sweep import setting_name, stack_hparams
from acerjax.optim import FixedPointHyperParams
from acerjax.optim.fixed_point_options import OPTION_CHOICES

_MODULES = ("actor_fixed_point", "critic_fixed_point")
_FP_FIELDS = tuple(f.name for f in dataclasses.fields(FixedPointHyperParams))
_LEAVES = tuple(
    f.name for f in dataclasses.fields(AcerHParams) if f.name not in _MODULES
)
_REPLAY_IMPLS = ("auto", "xla", "pallas")

Value = bool | int | float | str


@dataclasses.dataclass(frozen=True)
class Arm:
    """One setting of a grid, run with ``seeds`` seeds.

    Attributes:
      name: the setting's name (the CSV's ``setting`` column).
      overrides: ``((key, value), ...)`` applied to the base, in order (keys
        as in the module docstring).
      seeds: runs of this setting.
      question: the ablation axis the arm belongs to (the analysis groups
        arms by it).
    """

    name: str
    overrides: tuple[tuple[str, Value], ...] = ()
    seeds: int = 10
    question: str = "arms"

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"arm name must be a non-empty string, got {self.name!r}")
        check_int(f"arm {self.name!r}: seeds", self.seeds)
        for key, value in self.overrides:
            _check_override(self.name, key, value)

    @property
    def static(self) -> tuple[tuple[str, Value], ...]:
        """The overrides that change the program (sorted)."""
        return tuple(sorted((k, v) for k, v in self.overrides if _is_static(k)))


def _is_static(key: str) -> bool:
    return key == "replay_impl"


def _check_override(arm: str, key: str, value: Any) -> None:
    """A ``ValueError`` naming the arm and the key unless ``key = value`` is valid."""
    where = f"arm {arm!r}: {key}"
    module, _, field = key.rpartition(".")
    if key == "replay_impl":
        if value not in _REPLAY_IMPLS:
            raise ValueError(f"{where} must be one of {_REPLAY_IMPLS}, got {value!r}")
    elif key == "constant":
        if value != "fixed_point" and not _positive_number(value):
            raise ValueError(
                f"{where} must be 'fixed_point' or a step-size > 0, got {value!r}"
            )
    elif module in ("fixed_point", *_MODULES):
        if field not in _FP_FIELDS:
            raise ValueError(
                f"{where}: unknown fixed-point field {field!r}; one of {_FP_FIELDS}"
            )
        if field in OPTION_CHOICES:
            if value not in OPTION_CHOICES[field]:
                raise ValueError(
                    f"{where} must be one of {OPTION_CHOICES[field]}, got {value!r}"
                )
        elif not _number(value):
            raise ValueError(f"{where} must be a number, got {value!r}")
    elif module == "" and key in _LEAVES:
        is_flag = key == "use_fixed_point" and isinstance(value, bool)
        if not (_number(value) or is_flag):
            raise ValueError(f"{where} must be a number, got {value!r}")
    else:
        raise ValueError(
            f"{where}: unknown key; one of {_LEAVES}, fixed_point.<field>,"
            " actor_fixed_point.<field>, critic_fixed_point.<field>, constant,"
            " replay_impl"
        )


def _number(value: Any) -> bool:
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    return ok and math.isfinite(value)


def _positive_number(value: Any) -> bool:
    return _number(value) and value > 0


def apply_arm(config: AcerConfig, arm: Arm) -> tuple[AcerConfig, AcerHParams]:
    """The arm's config (its ``replay_impl``) and hparams (its other overrides).

    The config is ``config`` with the arm's ``replay_impl`` (validated by
    :class:`AcerConfig`); the hparams are ``config.hparams`` with every
    other override, one learner's scalar leaves.

    Example:
      >>> from acerjax.acer import octopus_preset
      >>> arm = Arm("k0=0", (("fixed_point.k0", 0),))
      >>> _, hp = apply_arm(octopus_preset(), arm)
      >>> hp.actor_fixed_point.k0, hp.critic_fixed_point.k0
      (0, 0)
    """
    hp = config.hparams
    replay_impl = config.replay_impl
    for key, value in arm.overrides:
        if key == "replay_impl":
            replay_impl = value
        elif key == "constant":
            hp = _constant(hp, value)
        else:
            module, _, field = key.rpartition(".")
            if not module:  # a leaf of AcerHParams
                hp = hp.replace(**{field: value})
                continue
            for name in _MODULES if module == "fixed_point" else (module,):
                fp = getattr(hp, name).replace(**{field: value})
                hp = hp.replace(**{name: fp})
    if not arm.static:
        return config, hp  # the base program's own config
    try:
        config = config.replace(replay_impl=replay_impl)
    except ValueError as err:
        raise ValueError(f"arm {arm.name!r}: {err}") from None
    return config, hp


def _constant(hp: AcerHParams, value: Value) -> AcerHParams:
    if value == "fixed_point":
        return hp.replace(use_fixed_point=True)
    return hp.replace(
        use_fixed_point=False, actor_step_size=value, critic_step_size=value
    )


def program_tag(arm: Arm) -> str:
    """The program of an arm as a file-name part: ``""`` for the base program.

    Example:
      >>> program_tag(Arm("x", (("fixed_point.scaling", "decay"),
      ...                      ("replay_impl", "xla"))))
      'replay_impl-xla'
    """
    parts = [f"{k.rpartition('.')[2]}-{v}" for k, v in arm.static]
    return "_".join(parts)


@dataclasses.dataclass(frozen=True)
class Program:
    """Arms that share one compiled program: one sweep.

    Attributes:
      tag: :func:`program_tag` of its arms (``""``: the base program).
      config: the config every arm of it runs under.
      arms: its arms, in grid order.
    """

    tag: str
    config: AcerConfig
    arms: tuple[Arm, ...]

    @property
    def learners(self) -> int:
        return sum(a.seeds for a in self.arms)

    def sweep_name(self, name: str) -> str:
        """The sweep's file prefix: ``name`` or ``name-tag``."""
        return f"{name}-{self.tag}" if self.tag else name


def programs(config: AcerConfig, arms: Sequence[Arm]) -> list[Program]:
    """The arms grouped by their ``replay_impl``, the base program first.

    Raises:
      ValueError: a repeated arm name, or an arm the config refuses (named).
    """
    names = [a.name for a in arms]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f"arm names repeat: {repeated}")
    groups: dict[tuple, list[Arm]] = {}
    for arm in arms:
        apply_arm(config, arm)  # refuses a bad arm before anything runs
        groups.setdefault(arm.static, []).append(arm)
    # A stable sort: the base program first, the others in grid order.
    out = []
    for _, group in sorted(groups.items(), key=lambda kv: kv[0] != ()):
        program_config, _ = apply_arm(config, group[0])
        out.append(Program(program_tag(group[0]), program_config, tuple(group)))
    return out


def static_key(config: AcerConfig) -> tuple:
    """What fixes a config's program among the settings an arm may change."""
    return (("replay_impl", config.replay_impl),)


def learner_batch(
    config: AcerConfig, arms: Sequence[Arm]
) -> tuple[AcerHParams, list[str], list[int]]:
    """The arms' learners as one batch: ``(hparams [B], names, seed_of)``.

    Arm-major: the ``seeds`` learners of the first arm (seeds 0, 1, …), then
    the next arm's. Every arm must run under ``config``'s ``replay_impl``
    (one program; see :func:`programs`).

    Raises:
      ValueError: an arm whose ``replay_impl`` differs from ``config``'s.
    """
    settings, names, seed_of = [], [], []
    for arm in arms:
        arm_config, hp = apply_arm(config, arm)
        if static_key(arm_config) != static_key(config):
            raise ValueError(
                f"arm {arm.name!r} changes the program ({dict(arm.static)}):"
                " it needs its own program (acerjax.experiment.ablation.programs;"
                " experiments/octopus_study.py runs each in turn)"
            )
        settings += [hp] * arm.seeds
        names += [arm.name] * arm.seeds
        seed_of += list(range(arm.seeds))
    return stack_hparams(settings), names, seed_of


def axis_arms(
    key: str, values: Iterable[Value], *, seeds: int, question: str | None = None
) -> list[Arm]:
    """One arm per value of ``key`` on top of the base (one factor at a time).

    Names: ``fixed_point`` / ``const_1e-02`` for ``constant`` (as
    :func:`~acerjax.acer.hparam_grid` names them), else ``"{key}={value}"``
    with ``fixed_point.`` left out and ``actor_fixed_point.`` written
    ``actor.`` (``critic.`` likewise).

    Example:
      >>> [a.name for a in axis_arms("fixed_point.k0", [0, 5], seeds=2)]
      ['k0=0', 'k0=5']
      >>> axis_arms("actor_fixed_point.alpha0", [0.05], seeds=2)[0].name
      'actor.alpha0=0.05'
    """
    short = key.removeprefix("fixed_point.")
    for name in _MODULES:
        short = short.replace(f"{name}.", f"{name.removesuffix('_fixed_point')}.")
    arms = []
    for value in values:
        if key == "constant":
            name = _constant_name(value)
        else:
            name = f"{short}={value:g}" if _number(value) else f"{short}={value}"
        arms.append(Arm(name, ((key, value),), seeds, question or key))
    return arms


def _constant_name(value: Value) -> str:
    if value == "fixed_point":
        return "fixed_point"
    if not _positive_number(value):
        raise ValueError(
            f"constant must be 'fixed_point' or a step-size > 0: {value!r}"
        )
    return setting_name(_constant(AcerHParams(), value))


def parse_grid(data: Mapping[str, Any], *, seeds: int = 10) -> list[Arm]:
    """The arms of a grid file's content (see the module docstring).

    ``seeds``: the seeds of an entry that names none, unless the grid's own
    top-level ``seeds`` says otherwise.

    Raises:
      ValueError: an unknown entry or key, or a bad value (named).
    """
    unknown = set(data) - {"seeds", "arm", "axis"}
    if unknown:
        raise ValueError(
            f"grid: unknown entries {sorted(unknown)}; use seeds, arm, axis"
        )
    seeds = data.get("seeds", seeds)
    check_int("grid: seeds", seeds)
    arms = []
    for i, entry in enumerate(data.get("axis", [])):
        _check_entry(f"axis {i}", entry, {"key", "values", "seeds", "question"})
        if "key" not in entry or not entry.get("values"):
            raise ValueError(f"grid: axis {i} needs a key and a non-empty values list")
        arms += axis_arms(
            entry["key"],
            entry["values"],
            seeds=entry.get("seeds", seeds),
            question=entry.get("question"),
        )
    for i, entry in enumerate(data.get("arm", [])):
        _check_entry(f"arm {i}", entry, {"name", "set", "seeds", "question"})
        if "name" not in entry:
            raise ValueError(f"grid: arm {i} needs a name")
        overrides = tuple(entry.get("set", {}).items())
        arms.append(
            Arm(
                entry["name"],
                overrides,
                entry.get("seeds", seeds),
                entry.get("question", "arms"),
            )
        )
    if not arms:
        raise ValueError("grid: no arm and no axis: nothing to run")
    return arms


def _check_entry(where: str, entry: Any, allowed: set[str]) -> None:
    if not isinstance(entry, Mapping):
        raise ValueError(f"grid: {where} must be a table, got {entry!r}")
    unknown = set(entry) - allowed
    if unknown:
        raise ValueError(
            f"grid: {where}: unknown fields {sorted(unknown)}; use {sorted(allowed)}"
        )


def load_grid(path: str | pathlib.Path, *, seeds: int = 10) -> list[Arm]:
    """The arms of a ``.toml`` or ``.json`` grid file (:func:`parse_grid`)."""
    path = pathlib.Path(path)
    if path.suffix == ".toml":
        data = tomllib.loads(path.read_text())
    elif path.suffix == ".json":
        data = json.loads(path.read_text())
    else:
        raise ValueError(f"grid file must end in .toml or .json: {path}")
    return parse_grid(data, seeds=seeds)


def describe_arms(arms: Sequence[Arm]) -> list[list[Any]]:
    """The arms as JSON-ready rows ``[name, question, seeds, overrides]``."""
    return [[a.name, a.question, a.seeds, [list(o) for o in a.overrides]] for a in arms]
