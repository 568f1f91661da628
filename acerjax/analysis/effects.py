"""Effects of an ablation: each setting against a reference on a final stage.

A sweep's episode rows (:data:`acerjax.analysis.curves.CURVE_COLUMNS`) give,
per run (seed) and stage ``[start, stop)`` of episodes, three numbers: the
success ratio, the mean return and the mean length of the successful
episodes (the steps the arm needs to reach the goal). Runs are the
independent samples (episodes of one run are not), so every test here is on
the per-run numbers:

* the effect is the difference of the means over runs, setting − reference,
  with the 95 % confidence interval of Welch's t (unequal variances);
* its p-value is Welch's; ``distribution=True`` adds the two-sample
  Kolmogorov–Smirnov p-value (the per-run numbers of the two sides drawn
  from one distribution?).

A run without an episode in the stage (frozen by fault isolation) is left
out, and a run without a successful episode has no success length; each
effect says how many runs it rests on. The verdict is ``"higher"`` or
``"lower"`` where the interval excludes 0, else ``"no difference detected
at n₁/n₂ seeds"``; fewer than 2 runs on a side: ``"too few runs"`` (none:
a setting all of whose runs diverged, or never succeeded).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
from scipy import stats

METRICS = ("success", "return", "success_length")
"""The per-run numbers of a stage, in the order the tables show them."""

METRIC_LABELS = {
    "success": "success ratio",
    "return": "return",
    "success_length": "steps per successful episode",
}


def _flag(value: object) -> float:
    if isinstance(value, str) and value in ("True", "False"):
        return float(value == "True")
    return float(value)


def per_run(
    rows: Iterable[Mapping[str, object]], start: int, stop: int
) -> dict[str, dict[str, np.ndarray]]:
    """``{setting: {metric: [runs]}}`` over the episodes ``[start, stop)``.

    Settings in order of first appearance; within one, runs by seed. A row
    written twice (a resumed run re-logs a chunk) counts once (its last copy).
    """
    episodes: dict[str, dict[int, dict[int, Mapping[str, object]]]] = {}
    for r in rows:
        e = int(r["episode"])
        if start <= e < stop:
            by_seed = episodes.setdefault(str(r["setting"]), {})
            by_seed.setdefault(int(r["seed"]), {})[e] = r
    out = {}
    for setting, by_seed in episodes.items():
        values: dict[str, list[float]] = {m: [] for m in METRICS}
        for seed in sorted(by_seed):
            inside = list(by_seed[seed].values())
            success = np.array([_flag(r["success"]) for r in inside])
            length = np.array([float(r["length"]) for r in inside])
            values["success"].append(success.mean())
            values["return"].append(np.mean([float(r["return"]) for r in inside]))
            hits = length[success > 0]
            values["success_length"].append(hits.mean() if hits.size else math.nan)
        out[setting] = {m: np.array(v) for m, v in values.items()}
    return out


@dataclasses.dataclass(frozen=True)
class Effect:
    """One setting against the reference on one metric of a stage.

    Attributes:
      setting, reference: the two settings' names.
      metric: a key of :data:`METRICS`.
      n, n_reference: runs with a value on each side.
      mean, mean_reference: means over those runs.
      diff: ``mean − mean_reference``.
      low, high: the 95 % confidence interval of ``diff`` (Welch's t; NaN
        with fewer than 2 runs on a side).
      p: Welch's two-sided p-value (NaN where undefined).
      ks_p: the two-sample Kolmogorov–Smirnov p-value (NaN unless asked).
    """

    setting: str
    reference: str
    metric: str
    n: int
    n_reference: int
    mean: float
    mean_reference: float
    diff: float
    low: float
    high: float
    p: float
    ks_p: float = math.nan

    @property
    def verdict(self) -> str:
        """``higher``/``lower`` (the interval excludes 0) or no difference."""
        if self.n == 0:
            return "no run has a value in the stage"
        if min(self.n, self.n_reference) < 2:
            return "too few runs"
        if self.low > 0:
            return "higher"
        if self.high < 0:
            return "lower"
        return f"no difference detected at {self.n}/{self.n_reference} seeds"


def effect(
    setting: str,
    values: np.ndarray,
    reference: str,
    reference_values: np.ndarray,
    metric: str,
    *,
    distribution: bool = False,
    level: float = 0.95,
) -> Effect:
    """``values`` (per run) against ``reference_values``: Welch's t (and KS).

    NaN entries (no value for that run) are dropped first.

    Example:
      >>> e = effect("a", np.array([1.0, 2.0, 3.0]), "b", np.array([1.0, 2.0]),
      ...            "return")
      >>> e.diff, e.verdict
      (0.5, 'no difference detected at 3/2 seeds')
    """
    a = np.asarray(values, np.float64)
    b = np.asarray(reference_values, np.float64)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    nan = math.nan
    mean_a = float(a.mean()) if a.size else nan
    mean_b = float(b.mean()) if b.size else nan
    low = high = p = ks_p = nan
    if a.size >= 2 and b.size >= 2:
        if a.var() == 0 and b.var() == 0:
            # No spread on either side (e.g. every run always succeeds):
            # the difference is exact, there is no sampling interval.
            low = high = mean_a - mean_b
            p = 1.0 if low == 0 else 0.0
        else:
            test = stats.ttest_ind(a, b, equal_var=False)
            ci = test.confidence_interval(level)
            low, high, p = float(ci.low), float(ci.high), float(test.pvalue)
        if distribution:
            ks_p = float(stats.ks_2samp(a, b).pvalue)
    return Effect(
        setting=setting,
        reference=reference,
        metric=metric,
        n=int(a.size),
        n_reference=int(b.size),
        mean=mean_a,
        mean_reference=mean_b,
        diff=mean_a - mean_b,
        low=low,
        high=high,
        p=p,
        ks_p=ks_p,
    )


def effects(
    runs: Mapping[str, Mapping[str, np.ndarray]],
    reference: str,
    settings: Sequence[str],
    *,
    reference_runs: Mapping[str, Mapping[str, np.ndarray]] | None = None,
    distribution: bool = False,
) -> list[Effect]:
    """Every setting of ``settings`` against ``reference`` on every metric.

    ``runs``: :func:`per_run`'s output; the reference is looked up in
    ``reference_runs`` (default ``runs``), e.g. another program's results.
    A setting missing from ``runs`` (no run has an episode in the stage:
    all diverged, or the run has not got there) gets effects with ``n = 0``,
    so the tables say so instead of leaving it out.
    """
    ref = (reference_runs or runs)[reference]
    none = np.array([])
    out = []
    for setting in settings:
        for metric in METRICS:
            out.append(
                effect(
                    setting,
                    runs[setting][metric] if setting in runs else none,
                    reference,
                    ref[metric],
                    metric,
                    distribution=distribution,
                )
            )
    return out


def _num(x: float, digits: int) -> str:
    return "—" if not math.isfinite(x) else f"{x:.{digits}f}"


def markdown_table(rows: Sequence[Effect], *, digits: Mapping[str, int]) -> str:
    """The effects as a Markdown table, one row per setting and metric."""
    with_ks = any(math.isfinite(e.ks_p) for e in rows)
    head = (
        "| setting | metric | seeds | mean | reference mean | difference"
        " [95 % CI] | Welch p |" + (" KS p |" if with_ks else "") + " conclusion |"
    )
    lines = [head, "|---" * (8 + with_ks) + "|"]
    for e in rows:
        d = digits.get(e.metric, 2)
        ci = f"{_num(e.diff, d)} [{_num(e.low, d)}, {_num(e.high, d)}]"
        cells = [
            e.setting,
            METRIC_LABELS.get(e.metric, e.metric),
            f"{e.n}/{e.n_reference}",
            _num(e.mean, d),
            _num(e.mean_reference, d),
            ci,
            _num(e.p, 3),
            *([_num(e.ks_p, 3)] if with_ks else []),
            e.verdict,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def effects_csv_rows(question: str, rows: Sequence[Effect]) -> list[dict]:
    """The effects as CSV-ready dicts (a ``question`` column first)."""
    return [
        {"question": question, **dataclasses.asdict(e), "verdict": e.verdict}
        for e in rows
    ]


def plot_question(
    curves: Mapping[str, object],
    runs: Mapping[str, Mapping[str, np.ndarray]],
    settings: Sequence[str],
    path: str,
    *,
    title: str = "",
    stage: tuple[int, int] | None = None,
) -> None:
    """One question's figure: return curves, and the final stage per setting.

    Left: the across-seed mean return per episode of each setting
    (``curves``: :func:`~acerjax.analysis.learning_curves` output). Right: per
    setting, the mean success ratio of the stage over runs with its 95 %
    t interval (``runs``: :func:`per_run` output).
    """
    # Figure objects, not pyplot: no global backend is chosen or changed.
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4))
    left, right = fig.subplots(1, 2)
    # One colour per setting in both panels (a diverged setting has a curve
    # but no final stage).
    colour = {s: f"C{i % 10}" for i, s in enumerate(settings)}
    shown = [s for s in settings if s in curves]
    for s in shown:
        c = curves[s]
        left.plot(c.episode, c.return_mean, label=s, lw=1.2, color=colour[s])
    if stage is not None:
        left.axvspan(stage[0], stage[1] - 1, color="grey", alpha=0.15, lw=0)
    left.set(xlabel="episode", ylabel="mean return over seeds")
    left.legend(fontsize=7)
    present = [s for s in settings if s in runs]
    for y, s in enumerate(present):
        v = runs[s]["success"][np.isfinite(runs[s]["success"])]
        mean = v.mean() if v.size else math.nan
        half = (
            stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size)
            if v.size > 1
            else 0.0
        )
        right.errorbar(mean, y, xerr=half, fmt="o", capsize=3, color=colour[s])
    right.set_yticks(
        range(len(present)),
        [f"{s} (n={runs[s]['success'].size})" for s in present],
        fontsize=7,
    )
    right.invert_yaxis()
    right.set(xlabel="success ratio, final stage (mean, 95 % CI)")
    right.set_xlim(-0.02, 1.02)
    if title:
        fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
