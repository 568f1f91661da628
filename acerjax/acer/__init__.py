"""Actor–critic with experience replay (Wawrzyński & Tanwani 2013, Algorithms 2, 4)."""

from acerjax.acer.config import (
    AcerConfig,
    AcerHParams,
    canonicalize_hparams,
    k_max_for_tail,
    validate_hparams,
)
from acerjax.acer.estimators import (
    CoefficientSum,
    accumulate_coefficient,
    randomized_truncated_coefficient,
    truncation_from_bits,
)
from acerjax.acer.faults import FaultState, all_finite
from acerjax.acer.intensity import LinearRamp
from acerjax.acer.networks import AcerNetworks, make_acer_networks, make_mlp
from acerjax.acer.policies import GaussianPolicy, SoftmaxPolicy, make_policy
from acerjax.acer.presets import (
    half_cheetah_preset,
    octopus_preset,
    paper_half_cheetah_preset,
)
from acerjax.acer.replay import (
    ReplayBuffer,
    Transition,
    TransitionLayout,
    Window,
    buffer_add,
    buffer_init,
    offset_from_bits,
    read_window,
)
from acerjax.acer.replay_step import (
    AgentState,
    ReplayInfo,
    ReplayStepSpec,
    actor_coefficient,
    agent_init,
    critic_coefficient,
    make_replay_step,
    replay_bits,
    window_rows,
)
from acerjax.acer.step_rules import (
    OPTAX_METHODS,
    FixedPointRule,
    OptaxMethod,
    OptaxMixtureRule,
    OptaxRule,
    StepRule,
)
from acerjax.acer.sweep import hparam_grid, setting_name, setting_names, stack_hparams
from acerjax.acer.train import (
    EpisodeTable,
    Learner,
    LearnerState,
    make_learner,
    make_train,
)

__all__ = [
    "OPTAX_METHODS",
    "AcerConfig",
    "AcerHParams",
    "AcerNetworks",
    "AgentState",
    "CoefficientSum",
    "EpisodeTable",
    "FaultState",
    "FixedPointRule",
    "GaussianPolicy",
    "Learner",
    "LearnerState",
    "LinearRamp",
    "OptaxMethod",
    "OptaxMixtureRule",
    "OptaxRule",
    "ReplayBuffer",
    "ReplayInfo",
    "ReplayStepSpec",
    "SoftmaxPolicy",
    "StepRule",
    "Transition",
    "TransitionLayout",
    "Window",
    "accumulate_coefficient",
    "actor_coefficient",
    "agent_init",
    "all_finite",
    "buffer_add",
    "buffer_init",
    "canonicalize_hparams",
    "critic_coefficient",
    "half_cheetah_preset",
    "hparam_grid",
    "k_max_for_tail",
    "make_acer_networks",
    "make_learner",
    "make_mlp",
    "make_policy",
    "make_replay_step",
    "make_train",
    "offset_from_bits",
    "octopus_preset",
    "paper_half_cheetah_preset",
    "randomized_truncated_coefficient",
    "read_window",
    "replay_bits",
    "setting_name",
    "setting_names",
    "stack_hparams",
    "truncation_from_bits",
    "validate_hparams",
    "window_rows",
]
