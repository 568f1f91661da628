"""Sweeps: fixed-point and constant-step-size settings as one batch of leaves.

The paper compares the fixed-point learner with a grid of constant
step-sizes, 10 runs each (Section 6). Here one batch of
:class:`AcerHParams` (leading axis ``[B]``) holds all of them, so the sweep is
one ``jit(vmap(...))`` call; each learner's setting has a name
(``fixed_point``, ``const_1e-02``, …) for the results.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from acerjax.acer.config import AcerHParams, canonicalize_hparams, check_int


def setting_name(hparams: AcerHParams) -> str:
    """Name of one (unbatched, concrete) setting: ``fixed_point`` or ``const_1e-02``.

    Example:
      >>> setting_name(AcerHParams(use_fixed_point=False, actor_step_size=0.01,
      ...                          critic_step_size=0.01))
      'const_1e-02'
    """
    if bool(np.asarray(hparams.use_fixed_point)):
        return "fixed_point"
    actor = float(np.asarray(hparams.actor_step_size))
    critic = float(np.asarray(hparams.critic_step_size))
    if actor == critic:
        return f"const_{actor:.0e}"
    return f"const_a{actor:.0e}_c{critic:.0e}"


def setting_names(hparams: AcerHParams) -> list[str]:
    """Names of the settings of a batch (leading axis ``[B]``)."""
    n = np.asarray(hparams.use_fixed_point).reshape(-1).shape[0]
    return [
        setting_name(jax.tree.map(lambda x, i=i: np.asarray(x)[i], hparams))
        for i in range(n)
    ]


def stack_hparams(settings: Sequence[AcerHParams]) -> AcerHParams:
    """Stack settings into one batch with a leading ``[B]`` axis (float32/bool)."""
    settings = [canonicalize_hparams(s) for s in settings]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *settings)


def hparam_grid(
    base: AcerHParams,
    constant_step_sizes: Sequence[float],
    *,
    include_fixed_point: bool = True,
    num_seeds: int = 1,
) -> tuple[AcerHParams, list[str]]:
    """The paper's sweep: fixed point and constant β_θ = β_ν = β for each β.

    Returns ``(hparams [S * num_seeds], names)``, one name per learner, the
    fixed-point setting first (if ``include_fixed_point``), all settings
    sharing ``base``'s other leaves; setting-major: learner
    ``s * num_seeds + k`` is seed k of setting s.

    Example:
      >>> hp, names = hparam_grid(AcerHParams(), [1e-2, 1e-3], num_seeds=2)
      >>> names
      ['fixed_point', 'fixed_point', 'const_1e-02', 'const_1e-02', 'const_1e-03',
       'const_1e-03']

    References:
      Wawrzyński & Tanwani (2013), Section 6.1.3 (constant step-sizes 10⁻²–10⁻⁴).
    """
    check_int("num_seeds", num_seeds)
    settings = []
    if include_fixed_point:
        settings.append(base.replace(use_fixed_point=True))
    for beta in constant_step_sizes:
        settings.append(
            base.replace(
                use_fixed_point=False, actor_step_size=beta, critic_step_size=beta
            )
        )
    if not settings:
        raise ValueError("constant_step_sizes is empty and include_fixed_point=False")
    # Stacked per setting, then repeated: stacking one copy per learner costs
    # a dispatch per leaf and learner (minutes at 10⁴ seeds).
    stacked = jax.tree.map(
        lambda x: jnp.repeat(x, num_seeds, axis=0), stack_hparams(settings)
    )
    return stacked, [setting_name(s) for s in settings for _ in range(num_seeds)]
