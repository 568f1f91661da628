"""The numbers of docs/RESULTS.md's tables, recomputed from docs/results/.

Each section's table that cites a file under docs/results/ is rebuilt here
from that file (NumPy over the CSV rows, or the claims module's own
markdown) and compared cell by cell at the doc's rounding.
"""

import json
import pathlib
import re

import numpy as np

from acerjax.analysis.claims import (
    diverged_settings,
    equal_stages,
    markdown_tables,
    stage_stats,
)
from acerjax.analysis.curves import read_curves_csv

REPO = pathlib.Path(__file__).resolve().parents[1]
RESULTS = REPO / "docs" / "results"
DOC = (REPO / "docs" / "RESULTS.md").read_text()


def _section(title: str) -> str:
    """The text of the ``## title`` section."""
    start = DOC.index(f"\n## {title}\n")
    end = DOC.find("\n## ", start + 1)
    return DOC[start : end if end > 0 else None]


def _table(text: str, header: str) -> list[list[str]]:
    """The body rows (cells) of the markdown table whose header starts so."""
    lines = text[text.index(header) :].splitlines()
    rows = []
    for line in lines[2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def _numbers(cell: str) -> list[float]:
    """The numbers of a cell, "−" read as a minus, "**" and spaces ignored."""
    text = cell.replace("−", "-").replace("**", "").replace("\u2009", "")
    text = re.sub(r"(?<=\d) (?=\d{3}\b)", "", text)  # 40 106 → 40106
    return [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?(?:e-?\d+)?", text)]


def _runs(rows, setting, column="return"):
    """``[seeds, episodes]`` of one column of one setting."""
    mine = [r for r in rows if r["setting"] == setting]
    seeds = sorted({int(r["seed"]) for r in mine})
    episodes = 1 + max(int(r["episode"]) for r in mine)
    out = np.full((len(seeds), episodes), np.nan)
    for r in mine:
        value = r[column]
        value = {"True": 1.0, "False": 0.0}.get(value, value)
        out[seeds.index(int(r["seed"])), int(r["episode"])] = float(value)
    return out


def _close(doc_value: float, value: float, decimals: int):
    """The doc's number is ``value`` rounded to ``decimals`` (half a unit)."""
    assert abs(doc_value - value) <= 0.5 * 10**-decimals + 1e-9, (doc_value, value)


# --- Octopus arm at paper size (H100) -------------------------------------


def test_paper_size_stage_and_verdict_tables_are_the_claims_output():
    rows = read_curves_csv(RESULTS / "octopus_curves.csv")
    diverged = diverged_settings(RESULTS / "octopus_summary.json")
    stats = stage_stats(rows, equal_stages(240, 4))
    assert markdown_tables(stats, diverged=diverged) in _section(
        "Octopus arm at paper size (H100)"
    )


def test_paper_size_breakdown_table_is_the_json():
    ms = json.loads((RESULTS / "sweep_breakdown_h100.json").read_text())
    ms = ms["ms_per_env_step"]
    table = {
        r[0].split(" (")[0].split(":")[0]: r
        for r in _table(_section("Octopus arm at paper size (H100)"), "| part |")
    }
    full = table["the whole learner"]
    assert _numbers(full[1]) == [round(ms["full"], 2)]
    env = table["environment"]
    assert _numbers(env[1]) == [round(ms["env"], 2)]
    assert _numbers(env[2]) == [round(100 * ms["env"] / ms["full"], 1)]
    replay = [r for k, r in table.items() if k.startswith("the 100 replay")][0]
    assert _numbers(replay[1]) == [round(ms["replay"], 2)]
    host = [r for k, r in table.items() if k.startswith("host work")][0]
    assert _numbers(host[1])[0] == round(ms["host"], 2)


def test_paper_size_last_20_episodes_and_octopus_time():
    rows = read_curves_csv(RESULTS / "octopus_curves.csv")
    text = _section("Octopus arm at paper size (H100)")
    names = {
        "fixed point": "fixed_point",
        "β = 10⁻²": "const_1e-02",
        "β = 10⁻³": "const_1e-03",
        "β = 10⁻⁴": "const_1e-04",
    }
    last = _table(text, "| setting | return | efficiency |")
    assert len(last) == 4
    for cells in last:
        setting = names[cells[0]]
        ret = np.nanmean(_runs(rows, setting)[:, 220:240], axis=1)
        succ = np.nanmean(_runs(rows, setting, "success")[:, 220:240], axis=1)
        length = np.nanmean(_runs(rows, setting, "length")[:, 220:240], axis=1)
        mean, se = _numbers(cells[1])
        _close(mean, ret.mean(), 1)
        _close(se, ret.std(ddof=1) / np.sqrt(ret.size), 1)
        _close(_numbers(cells[2])[0], succ.mean(), 2)
        _close(_numbers(cells[3])[0], length.mean(), 0)
        hit = _runs(rows, setting, "success")[:, 220:240] > 0
        steps = _runs(rows, setting, "length")[:, 220:240][hit]
        _close(_numbers(cells[4])[0], steps.mean(), 0)
    times = _table(text, "| setting | octopus time |")
    for cells in times:
        lengths = _runs(rows, names[cells[0]], "length")[:, :240]
        steps = np.nansum(lengths, axis=1)
        _close(_numbers(cells[1])[0], (steps * 0.1 / 60).mean(), 0)
        if cells[2]:
            assert _numbers(cells[2]) == [steps.min(), steps.max()]


def test_paper_size_wall_clock_numbers_are_the_summary():
    summary = json.loads((RESULTS / "octopus_summary.json").read_text())
    text = _section("Octopus arm at paper size (H100)")
    chunks = summary["chunk_seconds"]
    steady = chunks[2:]
    assert f"ran for {summary['wall_seconds_this_process']:.0f} s" in text
    assert f"the restore ({chunks[0]:.1f} s)" in text
    assert f"compilation ({chunks[1]:.2f} s)" in text
    assert f"{min(steady):.2f}–{max(steady):.2f} s each" in text
    assert f"**{np.mean(steady) / 5000 * 1000:.2f} ms per environment step" in text


# --- Octopus arm, small default (CPU) ---------------------------------------


def test_small_default_tables_are_the_claims_output():
    folder = RESULTS / "octopus_small_cpu"
    rows = read_curves_csv(folder / "octopus_curves.csv")
    stats = stage_stats(rows, equal_stages(20, 4))  # the report's 4 stages
    diverged = diverged_settings(folder / "octopus_summary.json")
    assert markdown_tables(stats, diverged=diverged) in _section(
        "Octopus arm, small default (CPU)"
    )


def test_small_default_replication_and_pooled_test():
    from acerjax.analysis.claims import compare_to_constants, verdict_table

    section = _section("Octopus arm, small default (CPU)")
    second = read_curves_csv(RESULTS / "octopus_small_cpu_seed1" / "octopus_curves.csv")
    assert verdict_table(stage_stats(second, equal_stages(20, 4))) in section
    first = read_curves_csv(RESULTS / "octopus_small_cpu" / "octopus_curves.csv")
    pooled = first + [dict(r, seed=str(int(r["seed"]) + 5)) for r in second]
    (c,) = compare_to_constants(stage_stats(pooled, [(0, 20)]))
    assert (c.runs, c.runs_constant) == (10, 10)
    assert (
        f"by {c.advantage:.1f} [{c.ci_low:.1f}, {c.ci_high:.1f}] (Welch's t "
        f"{c.t:.1f}, df {c.df:.1f}, p = {c.p:.3f})"
    ) in " ".join(section.split())
    # The paper-size sweep's episodes 0–19 quoted beside it (--stages 12).
    paper = read_curves_csv(RESULTS / "octopus_curves.csv")
    early = [
        c
        for c in compare_to_constants(stage_stats(paper, [(0, 20)]))
        if c.constant == "const_1e-03"
    ][0]
    assert f"{early.advantage:.1f} [{early.ci_low:.1f}, {early.ci_high:.1f}]" in section


# --- the half-cheetahs ------------------------------------------------------


def _reward_per_step_table(section, folder, csv, header, first, last, length):
    rows = read_curves_csv(RESULTS / folder / csv)
    names = {"fixed point": "fixed_point", "β = 10⁻⁵": "const_1e-05"}
    table = _table(_section(section), header)
    assert len(table) == 2
    for cells in table:
        per_step = _runs(rows, names[cells[0]]) / length
        early = per_step[:, first[0] : first[1]].mean()
        late = per_step[:, last[0] : last[1]].mean(axis=1)
        _close(_numbers(cells[1])[0], early, 2)
        _close(_numbers(cells[2])[0], late.mean(), 2)
        _close(_numbers(cells[3])[0], late[0], 2)
        _close(_numbers(cells[4])[0], late[1], 2)


def test_cheetah_paper_time_scale_table():
    _reward_per_step_table(
        "Half-cheetah at the paper's time scale, small (CPU)",
        "cheetah_small_cpu",
        "cheetah_curves.csv",
        "| setting | episodes 0–9 |",
        (0, 10),
        (150, 160),
        250,
    )
    summary = json.loads(
        (RESULTS / "cheetah_small_cpu" / "cheetah_summary.json").read_text()
    )
    wall = summary["wall_seconds_this_process"]
    text = _section("Half-cheetah at the paper's time scale, small (CPU)")
    assert f"ran {wall / 60:.1f} min ({wall:.0f} s" in text


def test_paper_half_cheetah_table():
    _reward_per_step_table(
        "The paper's own half-cheetah (dotRL's simulator), small (CPU)",
        "paper_cheetah_small_cpu",
        "paper_cheetah_curves.csv",
        "| setting | reward per step, episodes 0–9 |",
        (0, 10),
        (30, 40),
        500,
    )
    summary = json.loads(
        (RESULTS / "paper_cheetah_small_cpu" / "paper_cheetah_summary.json").read_text()
    )
    wall = summary["wall_seconds_this_process"]
    text = _section("The paper's own half-cheetah (dotRL's simulator), small (CPU)")
    assert f"wall {wall / 60:.1f} min ({wall:.0f} s" in text


def test_mjx_small_default_table():
    rows = read_curves_csv(RESULTS / "small_cpu" / "cheetah_curves.csv")
    names = {"fixed point": "fixed_point", "β = 10⁻⁵": "const_1e-05"}
    table = _table(_section("MJX half-cheetah, small default (CPU)"), "| setting |")
    assert len(table) == 2
    for cells in table:
        ret = _runs(rows, names[cells[0]])
        _close(_numbers(cells[1])[0], ret[:, 0:5].mean(), 1)
        _close(_numbers(cells[2])[0], ret[:, 15:20].mean(), 1)


def test_solver_table():
    files = {"(4, 50)": "4_50", "(4, 8)": "4_8", "(1, 4)": "1_4"}
    section = "MJX half-cheetah: return per solver setting (short learning runs, CPU)"
    table = _table(_section(section), "| solver |")
    assert len(table) == 3
    for cells in table:
        key = re.search(r"\(\d, \d+\)", cells[0])[0]
        path = RESULTS / "cheetah_solver_cpu" / f"cheetah_curves_{files[key]}.csv"
        rows = read_curves_csv(path)
        expected = [
            *_runs(rows, "fixed_point")[:, 15:20].mean(axis=1),
            *_runs(rows, "const_1e-05")[:, 15:20].mean(axis=1),
        ]
        for cell, value in zip(cells[1:], expected, strict=True):
            _close(_numbers(cell)[0], value, 1)
