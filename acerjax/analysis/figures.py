"""Paper-style figures of a sweep (Figs. 5–9 octopus, 11–13 half-cheetah)."""

from __future__ import annotations

import pathlib
from collections.abc import Collection

# Figure objects, not pyplot: no global backend is chosen or changed, so the
# library works the same in scripts, under CI and inline in a notebook.
from matplotlib.figure import Figure

from acerjax.analysis.curves import SettingCurves

_FIXED_POINT = "fixed_point"


def _sorted(curves: dict[str, SettingCurves]) -> list[SettingCurves]:
    """Fixed point first, then the constants from large to small."""

    def key(c: SettingCurves):
        if c.setting == _FIXED_POINT:
            return (0, 0.0)
        try:
            return (1, -float(c.setting.split("_", 1)[1]))
        except (IndexError, ValueError):
            return (2, 0.0)

    return sorted(curves.values(), key=key)


def _style(c: SettingCurves) -> dict:
    if c.setting == _FIXED_POINT:
        return {"color": "black", "lw": 2.0, "label": "fixed point"}
    return {"lw": 1.2, "label": c.setting.replace("const_", "β = ")}


def _save(fig, out_dir: pathlib.Path, name: str, title: str) -> pathlib.Path:
    path = out_dir / f"{name}.png"
    if title:
        fig.axes[0].set_title(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plot_sweep(
    curves: dict[str, SettingCurves],
    out_dir: str | pathlib.Path,
    *,
    prefix: str,
    x_label: str = "episode",
    with_success: bool = True,
    with_reward_per_step: bool = False,
    diverged: Collection[str] = (),
    title: str = "",
) -> list[pathlib.Path]:
    """Writes the paper's figures for one sweep as PNG files.

    Args:
      curves: ``learning_curves(...)`` output.
      out_dir: folder for the PNGs (created).
      prefix: file-name prefix, e.g. ``"octopus"``.
      x_label: label of the x axis.
      with_success: draw the efficiency figure (octopus; the cheetah has no goal).
      with_reward_per_step: draw the reward-per-step figures (half-cheetah,
        Figs. 11–12: return / duration, i.e. about the forward speed in m/s).
      diverged: settings whose every run became non-finite and was frozen
        (fault isolation): listed in the legends as "(all runs diverged)"
        with no curve, rather than drawn from the few episodes they finished.
      title: what run the figures show and the smoothing used (e.g.
        ``acerjax.experiment.sweep.figure_title``), drawn above each plot.

    Returns:
      The paths written: ``{prefix}_return``, ``_efficiency``, ``_duration``,
      ``_duration_fp`` (one-sigma band), ``_return_fp`` and ``_step_sizes``;
      with ``with_reward_per_step`` also ``_reward_per_step`` (every setting,
      one-sigma bands) and ``_reward_per_step_fp``.
    """
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ordered = [c for c in _sorted(curves) if c.setting not in diverged]
    paths = []

    def legend(ax):
        for name in diverged:
            label = name.replace("const_", "β = ") + " (all runs diverged)"
            ax.plot([], [], ls=":", color="grey", label=label)
        ax.legend(fontsize=8)

    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    for c in ordered:
        ax.plot(c.episode, c.return_mean, **_style(c))
    ax.set(xlabel=x_label, ylabel="average reward (episode return)")
    legend(ax)
    paths.append(_save(fig, out, f"{prefix}_return", title))

    if with_success:
        fig = Figure(figsize=(6, 4))
        ax = fig.subplots()
        for c in ordered:
            ax.plot(c.episode, c.success, **_style(c))
        ax.set(xlabel=x_label, ylabel="efficiency (ratio of runs reaching the goal)")
        ax.set_ylim(-0.02, 1.02)
        legend(ax)
        paths.append(_save(fig, out, f"{prefix}_efficiency", title))

    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    for c in ordered:
        ax.plot(c.episode, c.length_mean, **_style(c))
    ax.set(xlabel=x_label, ylabel="duration [steps]")
    legend(ax)
    paths.append(_save(fig, out, f"{prefix}_duration", title))

    per_step_label = "average reward per step"
    if with_reward_per_step:
        fig = Figure(figsize=(6, 4))
        ax = fig.subplots()
        for c in ordered:
            (line,) = ax.plot(c.episode, c.reward_per_step_mean, **_style(c))
            ax.fill_between(
                c.episode,
                c.reward_per_step_mean - c.reward_per_step_std,
                c.reward_per_step_mean + c.reward_per_step_std,
                color=line.get_color(),
                alpha=0.15,
            )
        ax.set(xlabel=x_label, ylabel=per_step_label + " (bands: one sigma)")
        legend(ax)
        paths.append(_save(fig, out, f"{prefix}_reward_per_step", title))

    if _FIXED_POINT in curves:
        fp = curves[_FIXED_POINT]
        bands = [
            ("duration_fp", fp.length_mean, fp.length_std, "duration [steps]"),
            ("return_fp", fp.return_mean, fp.return_std, "episode return"),
        ]
        if with_reward_per_step:
            bands.append(
                (
                    "reward_per_step_fp",
                    fp.reward_per_step_mean,
                    fp.reward_per_step_std,
                    per_step_label,
                )
            )
        for name, mean, std, label in bands:
            fig = Figure(figsize=(6, 4))
            ax = fig.subplots()
            ax.plot(fp.episode, mean, color="black", label="fixed point (mean)")
            ax.fill_between(
                fp.episode, mean - std, mean + std, alpha=0.3, label="one sigma"
            )
            ax.set(xlabel=x_label, ylabel=label)
            ax.legend(fontsize=8)
            paths.append(_save(fig, out, f"{prefix}_{name}", title))

        fig = Figure(figsize=(6, 4))
        ax = fig.subplots()
        ax.semilogy(fp.episode, fp.actor_step_size, label="actor")
        ax.semilogy(fp.episode, fp.critic_step_size, label="critic")
        ax.set(xlabel=x_label, ylabel="step-size (geometric mean, eq. 21)")
        ax.legend(fontsize=8)
        paths.append(_save(fig, out, f"{prefix}_step_sizes", title))
    return paths
