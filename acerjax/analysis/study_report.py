"""The report of an ablation study: one table and one figure per question.

A study (``experiments/octopus_study.py``) leaves in its folder one
``{program}_curves.csv`` per program (the sweep's CSV format, ``setting``
naming the arm) and ``study.json``: ``programs`` (``name``, ``arms``),
``arms`` (rows ``[name, question, seeds, overrides]``), ``reference`` (the arm
every other is compared with), ``final_stage`` (``[start, stop)`` episodes),
``episodes`` and ``calls`` (each call's ``date``, ``device``, ``backend``,
``commit``).
:func:`write_report` turns them into, in the same folder:

* ``questions/{question}_curves.csv``: the question's arms and the
  reference, in the same CSV format;
* ``effects.csv``: every arm × metric against the reference
  (:mod:`acerjax.analysis.effects`);
* ``tables.md``: one Markdown table per question;
* ``figures/{question}.png``: one figure per question.
"""

from __future__ import annotations

import csv
import json
import pathlib
from collections.abc import Collection, Mapping

from acerjax.analysis import effects as fx
from acerjax.analysis.curves import CURVE_COLUMNS, learning_curves, read_curves_csv


def write_report(
    out: str | pathlib.Path,
    *,
    titles: Mapping[str, str] | None = None,
    distribution: Collection[str] = (),
    digits: Mapping[str, int] | None = None,
) -> pathlib.Path:
    """Writes the study's report in ``out``; returns the path of ``tables.md``.

    Args:
      out: the study's folder (``study.json`` and the programs' CSVs).
      titles: ``{question: heading}`` (default: the question's name).
      distribution: the questions that also get the Kolmogorov–Smirnov test.
      digits: decimals per metric in the tables (default 2).
    """
    out = pathlib.Path(out)
    titles = titles or {}
    digits = digits or {}
    study = json.loads((out / "study.json").read_text())
    runs_on = "; ".join(
        dict.fromkeys(
            f"{c['device']} ({c['backend']}), {c['date']}, commit {c['commit']}"
            for c in study["calls"]
        )
    )
    reference = study["reference"]
    start, stop = study["final_stage"]
    program_of = {a: p["name"] for p in study["programs"] for a in p["arms"]}
    rows = {
        p["name"]: read_curves_csv(out / f"{p['name']}_curves.csv")
        if (out / f"{p['name']}_curves.csv").exists()
        else []
        for p in study["programs"]
    }
    runs = {name: fx.per_run(r, start, stop) for name, r in rows.items()}
    frozen = _frozen_runs(out, study)
    seeds = {name: n for name, _, n, _ in study["arms"]}
    ref_runs = runs[program_of[reference]]
    questions: dict[str, list[str]] = {}
    for name, question, _, _ in study["arms"]:
        if name != reference:
            questions.setdefault(question, []).append(name)
    (out / "questions").mkdir(exist_ok=True)
    (out / "figures").mkdir(exist_ok=True)
    lines = [
        f"Final stage: episodes {start}–{stop - 1} of {study['episodes']};"
        f" reference `{reference}`; run by {len(study['calls'])} calls on"
        f" {runs_on}.",
    ]
    all_effects = []
    if reference not in ref_runs:
        lines.append(f"\nNo run of `{reference}` has reached the final stage yet.")
        questions = {}
    for question, names in questions.items():
        present = {n: runs[program_of[n]][n] for n in names if n in runs[program_of[n]]}
        found = fx.effects(
            present,
            reference,
            names,
            reference_runs=ref_runs,
            distribution=question in distribution,
        )
        all_effects += fx.effects_csv_rows(question, found)
        q_rows = [
            r
            for n in [reference, *names]
            for r in rows[program_of[n]]
            if r["setting"] == n
        ]
        q_csv = out / "questions" / f"{question}_curves.csv"
        with q_csv.open("w", newline="") as f:
            writer = csv.DictWriter(f, CURVE_COLUMNS, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(q_rows)
        curves = learning_curves(q_rows, smooth=max(1, (stop - start) // 2))
        fx.plot_question(
            curves,
            {reference: ref_runs[reference], **present},
            [reference, *names],
            str(out / "figures" / f"{question}.png"),
            title=f"{question}: {runs_on}",
            stage=(start, stop),
        )
        with_ks = question in distribution
        test = "Welch's t and Kolmogorov–Smirnov" if with_ks else "Welch's t"
        lines += [
            "",
            f"### {question}: {titles.get(question, question)}",
            "",
            f"Per-seed means of the final stage; test: {test} on the seed means.",
            "",
            fx.markdown_table(found, digits=digits),
        ]
        diverged = [
            f"`{n}` {frozen[n]}/{seeds[n]}"
            for n in [reference, *names]
            if frozen.get(n)
        ]
        if diverged:
            lines += [
                "",
                "Runs frozen by fault isolation (diverged) during the run: "
                + ", ".join(diverged)
                + ".",
            ]
    if all_effects:
        with (out / "effects.csv").open("w", newline="") as f:
            writer = csv.DictWriter(f, list(all_effects[0]))
            writer.writeheader()
            writer.writerows(all_effects)
    tables = out / "tables.md"
    tables.write_text("\n".join(lines) + "\n")
    return tables


def _frozen_runs(out: pathlib.Path, study: Mapping) -> dict[str, int]:
    """``{arm: runs frozen}`` from the programs' summaries (the sweep's)."""
    counts: dict[str, int] = {}
    for program in study["programs"]:
        path = out / f"{program['name']}_summary.json"
        if path.exists():
            for name in json.loads(path.read_text()).get("faulted_learners", []):
                counts[name] = counts.get(name, 0) + 1
    return counts
