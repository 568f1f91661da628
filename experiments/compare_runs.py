"""Two runs of one sweep, setting by setting: are the final-stage returns alike?

    python experiments/compare_runs.py --before A.csv [A2.csv ...] \
        --after B.csv [B2.csv ...] [--episodes 20 30]

Reads ``<name>_curves.csv`` files (``experiments/octopus.py`` writes them; the
seeds of several files of one side are pooled as independent runs) and, for
every setting on both sides, compares the returns of the episodes in
``[first, last)`` (default: the last 10 episodes every learner finished)
with two-sample tests:

* Welch's t on the per-seed mean returns (the seeds are independent runs);
* Welch's t, a permutation test of the difference of means (20 000
  resamples, fixed seed) and Kolmogorov–Smirnov on the pooled episodes.
  Episodes of one seed are correlated, so these p-values are smaller than
  they should be: they flag a difference too readily, never too rarely.

Prints a Markdown table (means ± standard deviation over seeds).
"""

from __future__ import annotations

import argparse
import csv
import pathlib

import numpy as np
from scipy import stats


def read_returns(paths: list[pathlib.Path]) -> dict[str, dict[str, dict[int, float]]]:
    """``{setting: {run: {episode: return}}}``, run = ``file:seed``.

    A row written twice (a resumed run rewinds its CSV) keeps its last copy.
    """
    out: dict[str, dict[str, dict[int, float]]] = {}
    for i, path in enumerate(paths):
        with path.open(newline="") as f:
            for row in csv.DictReader(f):
                run = out.setdefault(row["setting"], {}).setdefault(
                    f"{i}:{row['seed']}", {}
                )
                run[int(row["episode"])] = float(row["return"])
    return out


def stage(runs, first: int | None, last: int | None) -> tuple[int, int]:
    """``[first, last)``; by default the last 10 episodes every learner has."""
    if last is None:
        last = min(
            len(episodes)
            for run in runs
            for seeds in run.values()
            for episodes in seeds.values()
        )
    return (max(0, last - 10) if first is None else first), last


def compare(before, after, first: int, last: int) -> list[str]:
    """The Markdown table rows, one per setting present in both runs."""
    rows = [
        "| setting | seeds | before: mean return | after: mean return"
        " | Welch p (seed means) | Welch p (episodes) | permutation p | KS p |",
        "|---|---|---|---|---|---|---|---|",
    ]
    rng = np.random.default_rng(0)
    for setting in [s for s in before if s in after]:
        per_seed, pooled = [], []
        for run in (before[setting], after[setting]):
            returns = [[run[s][e] for e in range(first, last)] for s in sorted(run)]
            per_seed.append(np.mean(returns, axis=1))
            pooled.append(np.ravel(returns))
        seed_p = stats.ttest_ind(*per_seed, equal_var=False).pvalue
        welch_p = stats.ttest_ind(*pooled, equal_var=False).pvalue
        perm_p = stats.permutation_test(
            pooled,
            lambda x, y: np.mean(x) - np.mean(y),
            n_resamples=20_000,
            rng=rng,
        ).pvalue
        ks_p = stats.ks_2samp(*pooled).pvalue
        means = [f"{np.mean(m):.0f} ± {np.std(m, ddof=1):.0f}" for m in per_seed]
        seeds = "/".join(str(len(m)) for m in per_seed)
        rows.append(
            f"| {setting} | {seeds} | {means[0]} | {means[1]} | {seed_p:.2f}"
            f" | {welch_p:.2f} | {perm_p:.2f} | {ks_p:.2f} |"
        )
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for side in ("before", "after"):
        p.add_argument(
            f"--{side}", type=pathlib.Path, nargs="+", required=True, help="CSVs"
        )
    p.add_argument(
        "--episodes",
        nargs=2,
        type=int,
        metavar=("FIRST", "LAST"),
        help="the final stage [FIRST, LAST) (default: the last 10 episodes)",
    )
    args = p.parse_args(argv)
    runs = [read_returns(args.before), read_returns(args.after)]
    first, last = stage(runs, *(args.episodes or (None, None)))
    print(f"final stage: episodes {first}–{last - 1}")
    print("\n".join(compare(*runs, first, last)))


if __name__ == "__main__":
    main()
