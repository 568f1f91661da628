"""The paper's claims, checked on a sweep's episode rows, stage by stage.

Section 6.1.3 of the paper claims that the fixed-point method "enables at
least as good performance of the learning algorithm, at any stage of its
operation, as given by any constant step-size", that constant step-sizes
≥ 0.1 are unstable, and that after 240 episodes the arm reaches the goal "in
about 100 steps with maximum efficiency". This module turns the CSV rows of a
sweep (:data:`acerjax.analysis.curves.CURVE_COLUMNS`) into the numbers that
check those claims:

* per setting and stage (a block of consecutive episodes): the mean return,
  the success ratio and the mean duration, each first averaged over the
  stage's episodes *per run* and then over runs, with the standard error
  across runs (runs are the independent samples, episodes of one run are not);
* per stage and constant: the fixed point's advantage in mean return with a
  95 % confidence interval, and Welch's t-test on the per-run means (valid at
  small n, unlike a z-test: its t distribution has Welch–Satterthwaite
  degrees of freedom) — ``"better"`` or ``"worse"`` when p < 0.05, else
  ``"tie"``; with fewer than :data:`MIN_SEEDS` runs in either setting the
  verdict is ``"too few seeds to call"``;
* the fixed point's geometric-mean step-sizes (eq. 21) per stage.

A run that produced no episode in a stage (frozen by fault isolation) is
left out of that stage; the row says how many runs it averaged.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import math
import pathlib
from collections.abc import Collection, Iterable, Mapping, Sequence

import numpy as np
from scipy import stats as sps

from acerjax.analysis.curves import geometric_mean

FIXED_POINT = "fixed_point"

# Below this many runs a setting in a stage, no verdict is given: Welch's t
# with 2–4 runs a side has 1–6 degrees of freedom, an interval too wide (and
# a normality assumption too untestable) to call a difference.
MIN_SEEDS = 5
# Two-sided level of the test and of the interval.
ALPHA = 0.05
TOO_FEW = "too few seeds to call"


@dataclasses.dataclass(frozen=True)
class StageStats:
    """One setting over one stage of episodes ``[start, stop)``.

    Attributes:
      setting: e.g. ``"fixed_point"``, ``"const_1e-02"``.
      start, stop: the stage's episodes.
      runs: runs with at least one episode in the stage.
      return_mean, return_se: mean over runs of the per-run mean return, and
        its standard error (std over runs / √runs; 0 for one run).
      success: mean over runs of the per-run success ratio.
      success_se: its standard error.
      length_mean: mean over runs of the per-run mean duration.
      success_length: mean duration of the stage's successful episodes (NaN
        if none): the steps the arm needs to reach the goal.
      actor_step_size, critic_step_size: geometric means (eq. 21) over runs
        and episodes of the stage.
    """

    setting: str
    start: int
    stop: int
    runs: int
    return_mean: float
    return_se: float
    success: float
    success_se: float
    length_mean: float
    success_length: float
    actor_step_size: float
    critic_step_size: float


@dataclasses.dataclass(frozen=True)
class Comparison:
    """The fixed point against one constant in one stage (mean return).

    Attributes:
      constant: the constant setting's name.
      start, stop: the stage.
      runs, runs_constant: the runs (seeds) of the fixed point and of the
        constant in the stage.
      advantage: fixed point minus constant, mean return.
      ci_low, ci_high: its 95 % confidence interval (Welch).
      t, df, p: Welch's t statistic on the per-run means, its degrees of
        freedom and the two-sided p-value (NaN below 2 runs a side).
      verdict: ``"better"`` / ``"worse"`` (p < 0.05), ``"tie"`` (no
        difference found), ``"too few seeds to call"`` (fewer than
        :data:`MIN_SEEDS` runs in either setting), ``"no runs"`` (the
        constant has no run in the stage) or ``"diverged"`` (every run of the
        constant was frozen, see ``compare_to_constants``).
    """

    constant: str
    start: int
    stop: int
    runs: int
    runs_constant: int
    advantage: float
    ci_low: float
    ci_high: float
    t: float
    df: float
    p: float
    verdict: str


def welch(
    mean_a: float, se_a: float, n_a: int, mean_b: float, se_b: float, n_b: int
) -> tuple[float, float, float, float]:
    """Welch's t-test of ``mean_a − mean_b`` from the two means and their errors.

    ``se`` is the standard error of a mean (std with ddof 1 over √n).

    Returns:
      ``(t, df, p, half_width)``: the statistic, the Welch–Satterthwaite
      degrees of freedom, the two-sided p-value and the half-width of the
      ``1 − ALPHA`` confidence interval of the difference. Two samples
      without spread give ``t = ±inf, p = 0`` if their means differ, else
      ``t = 0, p = 1``; fewer than 2 runs a side give NaNs.
    """
    nan = math.nan
    if n_a < 2 or n_b < 2:
        return nan, nan, nan, nan
    diff = mean_a - mean_b
    se = math.hypot(se_a, se_b)
    if se == 0:
        t = math.copysign(math.inf, diff) if diff else 0.0
        return t, float(n_a + n_b - 2), 0.0 if diff else 1.0, 0.0
    df = se**4 / (se_a**4 / (n_a - 1) + se_b**4 / (n_b - 1))
    t = diff / se
    p = float(2 * sps.t.sf(abs(t), df))
    return t, df, p, float(sps.t.ppf(1 - ALPHA / 2, df) * se)


def _number(value: object) -> float:
    if isinstance(value, str) and value in ("True", "False"):
        return float(value == "True")
    return float(value)


def _se(x: np.ndarray) -> float:
    return float(x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else 0.0


def stage_stats(
    rows: Iterable[Mapping[str, object]], stages: Sequence[tuple[int, int]]
) -> list[StageStats]:
    """Per (setting, stage) statistics, settings in order of first appearance.

    Args:
      rows: episode rows with the columns of ``CURVE_COLUMNS``.
      stages: ``[(start, stop), ...]`` episode ranges.

    Returns:
      One :class:`StageStats` per setting and stage (stages with no run are
      included with ``runs = 0`` and NaN statistics).
    """
    runs: dict[str, dict[int, list[Mapping[str, object]]]] = {}
    for r in rows:
        runs.setdefault(str(r["setting"]), {}).setdefault(int(r["seed"]), []).append(r)
    out = []
    for setting, by_seed in runs.items():
        for start, stop in stages:
            per_run = []
            for seed_rows in by_seed.values():
                inside = [r for r in seed_rows if start <= int(r["episode"]) < stop]
                if inside:
                    per_run.append(
                        {
                            c: np.array([_number(r[c]) for r in inside])
                            for c in (
                                "return",
                                "success",
                                "length",
                                "actor_step_size",
                                "critic_step_size",
                            )
                        }
                    )
            out.append(_summarise(setting, start, stop, per_run))
    return out


def _summarise(setting, start, stop, per_run) -> StageStats:
    if not per_run:
        nan = float("nan")
        return StageStats(setting, start, stop, 0, *([nan] * 8))
    ret = np.array([r["return"].mean() for r in per_run])
    succ = np.array([r["success"].mean() for r in per_run])
    length = np.array([r["length"].mean() for r in per_run])
    hits = np.concatenate([r["length"][r["success"] > 0] for r in per_run])
    actor = np.concatenate([r["actor_step_size"] for r in per_run])
    critic = np.concatenate([r["critic_step_size"] for r in per_run])
    return StageStats(
        setting=setting,
        start=start,
        stop=stop,
        runs=len(per_run),
        return_mean=float(ret.mean()),
        return_se=_se(ret),
        success=float(succ.mean()),
        success_se=_se(succ),
        length_mean=float(length.mean()),
        success_length=float(hits.mean()) if hits.size else float("nan"),
        actor_step_size=float(geometric_mean(actor)),
        critic_step_size=float(geometric_mean(critic)),
    )


def compare_to_constants(
    stats: Sequence[StageStats],
    *,
    reference: str = FIXED_POINT,
    diverged: Collection[str] = (),
    min_seeds: int = MIN_SEEDS,
) -> list[Comparison]:
    """The reference setting against every other setting, stage by stage.

    Welch's t-test on the per-run mean returns of the stage (:func:`welch`);
    below ``min_seeds`` runs in either setting the verdict is
    ``"too few seeds to call"`` (the statistics are still given).

    Settings in ``diverged`` (every run frozen by fault isolation) get the
    verdict ``"diverged"``: the few episodes they finished before freezing
    are no sample of their performance.
    """
    ref = {(s.start, s.stop): s for s in stats if s.setting == reference}
    out = []
    for s in stats:
        if s.setting == reference or (s.start, s.stop) not in ref:
            continue
        r = ref[(s.start, s.stop)]
        if s.setting in diverged or s.runs == 0:
            verdict = "diverged" if s.setting in diverged else "no runs"
            nan = math.nan
            out.append(
                Comparison(
                    s.setting, s.start, s.stop, r.runs, s.runs, *[nan] * 6, verdict
                )
            )
            continue
        advantage = r.return_mean - s.return_mean
        t, df, p, half = welch(
            r.return_mean, r.return_se, r.runs, s.return_mean, s.return_se, s.runs
        )
        if min(r.runs, s.runs) < max(min_seeds, 2):  # no test below 2
            verdict = TOO_FEW
        elif p < ALPHA:
            verdict = "better" if advantage > 0 else "worse"
        else:
            verdict = "tie"
        out.append(
            Comparison(
                s.setting,
                s.start,
                s.stop,
                r.runs,
                s.runs,
                advantage,
                advantage - half,
                advantage + half,
                t,
                df,
                p,
                verdict,
            )
        )
    return out


def equal_stages(episodes: int, count: int) -> list[tuple[int, int]]:
    """``count`` consecutive stages covering episodes ``0..episodes-1``."""
    edges = np.linspace(0, episodes, count + 1).round().astype(int)
    return [
        (int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a
    ]


def diverged_settings(summary_path: str | pathlib.Path) -> list[str]:
    """Settings all of whose runs are listed in the summary's ``faulted_learners``.

    The summary lists one setting name per faulted learner; a setting is
    diverged when that count equals its number of seeds (taken from the
    summary's ``learners`` / ``settings``: every setting has the same seeds).
    """
    summary = json.loads(pathlib.Path(summary_path).read_text())
    seeds = summary["learners"] // len(summary["settings"])
    counts = collections.Counter(summary["faulted_learners"])
    return [name for name in summary["settings"] if counts[name] == seeds]


def _fmt(x: float, spec: str = ".1f") -> str:
    return "—" if not math.isfinite(x) else format(x, spec)


def _p(p: float) -> str:
    return "—" if not math.isfinite(p) else "< 0.001" if p < 0.001 else f"{p:.3f}"


def markdown_tables(
    stats: Sequence[StageStats], *, diverged: Collection[str] = ()
) -> str:
    """Markdown: per-stage statistics, then the fixed point's verdicts.

    Settings in ``diverged`` are left out of the statistics (their rows would
    describe the few episodes before the freeze) and marked in the verdicts.
    """
    lines = [
        "| setting | episodes | runs | return (± se) | success (± se) "
        "| duration | steps to goal | β actor | β critic |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in stats:
        if s.setting in diverged:
            continue
        lines.append(
            f"| {s.setting} | {s.start}–{s.stop - 1} | {s.runs} "
            f"| {_fmt(s.return_mean)} ± {_fmt(s.return_se)} "
            f"| {_fmt(s.success, '.2f')} ± {_fmt(s.success_se, '.2f')} "
            f"| {_fmt(s.length_mean, '.0f')} | {_fmt(s.success_length, '.0f')} "
            f"| {_fmt(s.actor_step_size, '.2e')} | {_fmt(s.critic_step_size, '.2e')} |"
        )
    return "\n".join(lines) + "\n\n" + verdict_table(stats, diverged=diverged)


def verdict_table(
    stats: Sequence[StageStats],
    *,
    diverged: Collection[str] = (),
    min_seeds: int = MIN_SEEDS,
) -> str:
    """Markdown: the fixed point against each constant, stage by stage.

    One row per constant and stage: the runs of each side, the fixed point's
    advantage in mean return with its 95 % interval, Welch's t (degrees of
    freedom), p and the verdict (see :func:`compare_to_constants`).
    """
    lines = [
        "| fixed point vs | episodes | seeds (fp / c) | Δ return [95 % CI] "
        "| t (df) | p | verdict |",
        "|---|---|---:|---:|---:|---:|---|",
    ]
    for c in compare_to_constants(stats, diverged=diverged, min_seeds=min_seeds):
        ci = f"[{_fmt(c.ci_low)}, {_fmt(c.ci_high)}]" if math.isfinite(c.ci_low) else ""
        t = f"{_fmt(c.t, '.1f')} ({_fmt(c.df, '.1f')})" if math.isfinite(c.df) else "—"
        lines.append(
            f"| {c.constant} | {c.start}–{c.stop - 1} | {c.runs} / {c.runs_constant} "
            f"| {' '.join(filter(None, (_fmt(c.advantage), ci)))} | {t} "
            f"| {_p(c.p)} | {c.verdict} |"
        )
    return "\n".join(lines)


def verdict_note(min_seeds: int = MIN_SEEDS) -> str:
    """One line on how to read :func:`verdict_table`."""
    return (
        f"Welch's t on per-seed mean returns, two-sided, p < {ALPHA}: better or "
        f"worse, else tie; fewer than {min_seeds} seeds a setting: too few "
        "seeds to call"
    )


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m acerjax.analysis.claims CSV [--stages N] [--episodes E]``."""
    import argparse

    from acerjax.analysis.curves import read_curves_csv

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("csv", help="a sweep's *_curves.csv")
    p.add_argument("--stages", type=int, default=4, help="equal stages of episodes")
    p.add_argument("--episodes", type=int, default=None, help="default: the most")
    p.add_argument(
        "--summary",
        default=None,
        help="the sweep's *_summary.json: settings whose every learner faulted "
        "are reported as diverged",
    )
    args = p.parse_args(argv)
    rows = read_curves_csv(args.csv)
    episodes = args.episodes or 1 + max(int(r["episode"]) for r in rows)
    diverged = diverged_settings(args.summary) if args.summary else []
    stats = stage_stats(rows, equal_stages(episodes, args.stages))
    print(markdown_tables(stats, diverged=diverged))
    print(f"\n{verdict_note()}.")
    for name in diverged:
        print(f"\n{name}: every run diverged (frozen by fault isolation).")


if __name__ == "__main__":
    main()
