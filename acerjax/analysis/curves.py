"""Per-setting learning curves from per-(setting, seed, episode) rows.

The sweep scripts write one CSV row per finished episode of every learner with
the columns of :data:`CURVE_COLUMNS`. This module turns those rows into the
curves of the paper's figures: across-seed mean and one-sigma spread of the
return, the reward per step (return / duration: for the half-cheetahs the
forward speed less the penalties, Figs. 11–12), the forward speed, the success ratio
("efficiency", Fig. 6) and the duration (Figs. 7–8), and the geometric mean of
the step-sizes (eq. 21, Figs. 9 and 13). ``forward_speed`` is the episode's
mean forward speed in m/s (the half-cheetahs; empty, read as NaN, for the
octopus arm). CSVs written before the ``reward_per_step`` or
``forward_speed`` columns existed still load: the first is derived from the
return and the length, the second reads as NaN.
"""

from __future__ import annotations

import csv
import dataclasses
import pathlib
from collections.abc import Iterable, Mapping

import numpy as np

CURVE_COLUMNS = (
    "setting",
    "seed",
    "episode",
    "return",
    "length",
    "reward_per_step",
    "forward_speed",
    "success",
    "actor_step_size",
    "critic_step_size",
)


def geometric_mean(values: np.ndarray, axis: int | None = None) -> np.ndarray:
    """Geometric mean, eq. (21): ``exp(mean(ln β))``.

    The paper averages step-sizes geometrically "because it does not
    underweight very small step-sizes". Non-positive or non-finite entries are
    ignored (a frozen, faulty learner must not turn the curve into NaN).
    """
    values = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(values) & (values > 0)
    logs = np.where(ok, np.log(np.where(ok, values, 1.0)), 0.0)
    count = ok.sum(axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.exp(logs.sum(axis=axis) / count)


@dataclasses.dataclass(frozen=True)
class SettingCurves:
    """Curves of one setting over episodes ``0..E-1`` (E = episodes all seeds have).

    Attributes:
      setting: the setting's name, e.g. ``"fixed_point"`` or ``"const_1e-02"``.
      seeds: number of seeds (runs) averaged.
      episode: ``[E]`` episode index.
      return_mean, return_std: ``[E]`` across-seed mean / std of the return.
      success: ``[E]`` fraction of runs whose episode reached the goal.
      length_mean, length_std: ``[E]`` across-seed mean / std of the duration.
      reward_per_step_mean, reward_per_step_std: ``[E]`` across-seed mean / std
        of return / duration (for the half-cheetahs, speed less penalties).
      forward_speed_mean, forward_speed_std: ``[E]`` across-seed mean / std of
        the episode's mean forward speed, m/s (NaN without one).
      actor_step_size, critic_step_size: ``[E]`` geometric means across seeds.
    """

    setting: str
    seeds: int
    episode: np.ndarray
    return_mean: np.ndarray
    return_std: np.ndarray
    success: np.ndarray
    length_mean: np.ndarray
    length_std: np.ndarray
    actor_step_size: np.ndarray
    critic_step_size: np.ndarray
    reward_per_step_mean: np.ndarray
    reward_per_step_std: np.ndarray
    forward_speed_mean: np.ndarray
    forward_speed_std: np.ndarray


# The columns every CSV has; reward_per_step is derived from them and
# forward_speed (absent from older CSVs, empty for the octopus) is optional.
_READ_COLUMNS = tuple(
    c for c in CURVE_COLUMNS[3:] if c not in ("reward_per_step", "forward_speed")
)


def reward_per_step(episode_return: float, length: int) -> float:
    """``return / length``: the mean reward of one episode (0 for length 0)."""
    return float(episode_return) / length if length > 0 else 0.0


def read_curves_csv(path: str | pathlib.Path) -> list[dict[str, str]]:
    """Reads a curves CSV written by the sweep scripts into a list of rows."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _table(rows: list[Mapping[str, object]], column: str) -> np.ndarray:
    """``[seeds, episodes]`` array of one column; NaN where an episode is missing."""
    seeds = sorted({int(r["seed"]) for r in rows})
    episodes = max(int(r["episode"]) for r in rows) + 1
    out = np.full((len(seeds), episodes), np.nan)
    index = {s: i for i, s in enumerate(seeds)}
    for r in rows:
        value = r.get(column, "")
        if value in ("", None):  # an optional column, absent or empty
            continue
        if isinstance(value, str) and value in ("True", "False"):
            value = value == "True"
        out[index[int(r["seed"])], int(r["episode"])] = float(value)
    return out


def _smooth(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average over the last ``window`` episodes (last axis)."""
    if window <= 1:
        return x
    pad = [(0, 0)] * (x.ndim - 1) + [(1, 0)]
    csum = np.cumsum(np.pad(x, pad), axis=-1)  # csum[..., k] = sum(x[..., :k])
    end = np.arange(1, x.shape[-1] + 1)
    start = np.maximum(end - window, 0)
    return (csum[..., end] - csum[..., start]) / (end - start)


def learning_curves(
    rows: Iterable[Mapping[str, object]], *, smooth: int = 1
) -> dict[str, SettingCurves]:
    """Groups episode rows by setting and averages them over seeds.

    Args:
      rows: mappings with the keys of :data:`CURVE_COLUMNS` (strings from a CSV
        or Python values).
      smooth: trailing moving-average window over episodes applied to each run
        before averaging over runs (1 = none). The step-size curves are
        smoothed in the log domain, so they stay geometric means.

    Returns:
      ``{setting: SettingCurves}`` in order of first appearance, truncated to
      the episodes that every seed of that setting completed.
    """
    by_setting: dict[str, list[Mapping[str, object]]] = {}
    for r in rows:
        by_setting.setdefault(str(r["setting"]), []).append(r)
    curves = {}
    for setting, rs in by_setting.items():
        tables = {c: _table(rs, c) for c in (*_READ_COLUMNS, "forward_speed")}
        with np.errstate(invalid="ignore", divide="ignore"):
            tables["reward_per_step"] = np.where(
                tables["length"] > 0, tables["return"] / tables["length"], 0.0
            )
        complete = ~np.isnan(tables["return"]).any(axis=0)
        episodes = int(np.argmin(complete)) if not complete.all() else complete.size
        t = {c: v[:, :episodes] for c, v in tables.items()}
        ret, length = _smooth(t["return"], smooth), _smooth(t["length"], smooth)
        success = _smooth(t["success"], smooth)
        per_step = _smooth(t["reward_per_step"], smooth)
        speed = _smooth(t["forward_speed"], smooth)
        log_a = _smooth(np.log(np.clip(t["actor_step_size"], 1e-300, None)), smooth)
        log_c = _smooth(np.log(np.clip(t["critic_step_size"], 1e-300, None)), smooth)
        curves[setting] = SettingCurves(
            setting=setting,
            seeds=t["return"].shape[0],
            episode=np.arange(episodes),
            return_mean=ret.mean(0),
            return_std=ret.std(0),
            success=success.mean(0),
            length_mean=length.mean(0),
            length_std=length.std(0),
            actor_step_size=geometric_mean(np.exp(log_a), axis=0),
            critic_step_size=geometric_mean(np.exp(log_c), axis=0),
            reward_per_step_mean=per_step.mean(0),
            reward_per_step_std=per_step.std(0),
            forward_speed_mean=speed.mean(0),
            forward_speed_std=speed.std(0),
        )
    return curves
