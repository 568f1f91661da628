"""The scaffold of the sweep scripts in ``experiments/``: flags, checks, run, report.

A script describes itself as a :class:`SweepScript` (size presets, its own
flags, how to build a :class:`~acerjax.experiment.sweep.SweepSpec` from the
flags); :meth:`SweepScript.main` parses and checks the flags (bad input is one
line on stderr and exit status 2, naming the flag), runs or resumes the sweep
and prints where the results went, the fixed point's verdicts and the time.

Exit status: 0 the sweep is done; 2 bad flags or a checkpoint of another
configuration; 75 (:data:`~acerjax.experiment.runner.EXIT_STOPPED`) stopped by
SIGTERM or SIGINT after saving the chunk in flight: run the same command again
to go on.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import pathlib
import re
import sys
import time
from collections.abc import Callable, Mapping
from typing import IO, Any

from acerjax.experiment.writers import (
    add_writer_flags,
    check_writer_flags,
    make_writers,
)


class SweepParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line and that reads ``-1e-2``.

    argparse takes ``-1e-2`` for an unknown flag (it knows only ``-1`` and
    ``-.5`` as negative numbers), so ``--constants -1e-2`` would fail with
    "unrecognized arguments"; here any word starting ``-<digit>`` or
    ``-.<digit>`` is a value, which the flag's check then accepts or refuses.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-\.?\d")

    def error(self, message: str):
        """Exits with status 2 after one line: ``prog: error: message``."""
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def positive_int(text: str, minimum: int = 1) -> int:
    """An argparse type: an integer >= 1 (>= ``minimum``)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
    return value


def nonnegative_int(text: str) -> int:
    """An argparse type: an integer >= 0."""
    return positive_int(text, 0)


def step_size(text: str) -> float:
    """An argparse type: a finite step-size > 0, e.g. ``1e-2``."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a number such as 1e-2, got {text!r}"
        ) from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(
            f"a constant step-size must be a finite number > 0, got {text}"
        )
    return value


def seconds(text: str) -> float:
    """An argparse type: a finite number of seconds >= 0, e.g. ``180``."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a number of seconds, got {text!r}"
        ) from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def pick(args: argparse.Namespace, size: Mapping[str, Any], name: str) -> Any:
    """The flag ``name`` if given, else the size preset's value."""
    value = getattr(args, name)
    return size[name] if value is None else value


@dataclasses.dataclass(frozen=True)
class SweepScript:
    """One sweep script: what differs between ``octopus.py`` and ``cheetah.py``.

    Attributes:
      name: the sweep's name (file prefix of its results, default folder
        ``runs/{name}-{size}``).
      description: the ``--help`` text's first line.
      sizes: ``{size name: preset}``; a preset holds the defaults of
        ``seeds``, ``constants`` (floats), ``comp_steps``, ``chunk_steps`` and
        whatever ``build_spec`` reads. ``"small"`` is the default size.
      add_flags: adds the script's own flags to the parser.
      build_spec: ``(args, size preset) -> SweepSpec``; flags the user left
        unset are ``None`` (see :func:`pick`).
      smooth: moving-average window (episodes) of the figures.
      notes: ``{size name: text}`` printed after the report of a run of that
        size (e.g. what a small run can and cannot show).
    """

    name: str
    description: str
    sizes: Mapping[str, Mapping[str, Any]]
    add_flags: Callable[[argparse.ArgumentParser], None]
    build_spec: Callable[[argparse.Namespace, Mapping[str, Any]], Any]
    smooth: int = 10
    notes: Mapping[str, str] = dataclasses.field(default_factory=dict)

    def parser(self) -> SweepParser:
        """The flags every sweep script takes, then the script's own."""
        p = SweepParser(description=self.description)
        p.add_argument("--size", choices=sorted(self.sizes), default="small")
        p.add_argument("--seeds", type=positive_int, help="runs per setting")
        p.add_argument(
            "--constants",
            nargs="*",
            type=step_size,
            help="constant step-sizes compared with the fixed point, e.g. 1e-2 1e-3",
        )
        p.add_argument("--no-fixed-point", action="store_true")
        p.add_argument(
            "--comp-steps",
            type=nonnegative_int,
            help="replay steps per env step at most (0: no replay, nothing learnt)",
        )
        p.add_argument(
            "--chunk-steps",
            type=positive_int,
            help="env steps per jitted chunk (the grain of the log and of a stop)",
        )
        p.add_argument(
            "--checkpoint-every-s",
            type=seconds,
            help="wall-clock seconds between checkpoints (0: every chunk; "
            "default the sweep's, 180); the end and a stop are saved as well",
        )
        p.add_argument(
            "--replay-impl",
            choices=("auto", "xla", "pallas"),
            default="auto",
            help="the replay step: the XLA reference, the fused Pallas kernel "
            "(interpret mode, slow, off a GPU), or auto (default): the faster "
            "one measured for this device and these networks (docs/kernels.md)",
        )
        p.add_argument(
            "--grid",
            default=None,
            help="a TOML or JSON file of further settings on the learner axis "
            "(acerjax.experiment.ablation; numeric overrides only, seeds from "
            "--seeds unless the file names them)",
        )
        p.add_argument(
            "--out",
            default=None,
            help=f"results folder (default runs/{self.name}-SIZE, e.g. "
            f"runs/{self.name}-small)",
        )
        p.add_argument("--ckpt-dir", default=None, help="checkpoint folder")
        p.add_argument(
            "--no-resume",
            action="store_true",
            help="refuse to start if checkpoints exist",
        )
        p.add_argument("--seed", type=int, default=0, help="base PRNG seed")
        bar = p.add_mutually_exclusive_group()
        bar.add_argument(
            "--no-progress", action="store_true", help="no bar and no progress lines"
        )
        bar.add_argument(
            "--progress",
            action="store_true",
            help="draw the bar even when stderr is no terminal (by default a "
            "log that is no terminal gets one line per chunk)",
        )
        add_writer_flags(p)
        self.add_flags(p)
        return p

    def parse(self, argv: list[str] | None = None):
        """``(args, spec, out)``: the checked flags, the spec, the results folder.

        Raises:
          SystemExit: status 2 after a one-line error naming the flag.
        """
        # Joins a multi-process run when launched as one (docs/scaling.md),
        # before any JAX computation (build_spec's envs may use JAX); a no-op
        # otherwise.
        from acerjax.experiment.sharding import maybe_initialize_distributed

        p = self.parser()
        args = p.parse_args(argv)
        out = pathlib.Path(args.out or f"runs/{self.name}-{args.size}")
        for flag, path in (("--out", out), ("--ckpt-dir", args.ckpt_dir)):
            if path is not None and pathlib.Path(path).is_file():
                p.error(f"argument {flag}: {path} is a file, not a folder")
        if (error := check_writer_flags(args)) is not None:
            p.error(error)
        maybe_initialize_distributed()
        try:
            spec = self.build_spec(args, self.sizes[args.size])
            if args.checkpoint_every_s is not None:
                spec = dataclasses.replace(
                    spec, checkpoint_every_s=args.checkpoint_every_s
                )
        except ValueError as e:  # a combination of flags the spec refuses
            p.error(str(e))
        if args.grid is None:
            return args, spec, out
        try:
            return args, with_grid(spec, args.grid), out
        except (ValueError, OSError) as e:  # a bad or missing grid file
            p.error(f"argument --grid: {e}")

    def main(self, argv: list[str] | None = None, *, file: IO[str] | None = None):
        """Runs (or resumes) the sweep of ``argv`` and reports to ``file``.

        Returns:
          The :class:`~acerjax.experiment.sweep.SweepResult`.

        Raises:
          SystemExit: status 2 (bad flags, a foreign checkpoint), or
            ``EXIT_STOPPED`` after the report of a sweep a signal stopped.
        """
        from acerjax.experiment.checkpoint import CheckpointError
        from acerjax.experiment.memory import SweepTooLarge
        from acerjax.experiment.runner import EXIT_STOPPED
        from acerjax.experiment.sharding import is_primary
        from acerjax.experiment.sweep import run_sweep  # keeps --help fast

        start = time.perf_counter()
        args, spec, out = self.parse(argv)
        try:
            writers = make_writers(args, spec, out)
        except ValueError as e:
            self.parser().error(str(e))
        try:
            result = run_sweep(
                spec,
                out,
                ckpt_dir=args.ckpt_dir,
                resume=not args.no_resume,
                progress=False if args.no_progress else args.progress or None,
                smooth=self.smooth,
                writers=writers,
            )
        except (CheckpointError, FileExistsError, SweepTooLarge) as e:
            # E.g. the same --out with other flags: the checkpoint names the
            # differing fields; a traceback would add nothing.
            p = self.parser()
            p.exit(2, f"{p.prog}: error: {e}\n")
        if is_primary():
            report = sweep_report(result, wall_seconds=time.perf_counter() - start)
            note = self.notes.get(args.size)
            report += f"\n\n{note}" if note else ""
            print(report, file=file or sys.stdout, flush=True)
        if result.stopped_by_request:
            sys.exit(EXIT_STOPPED)
        return result


def with_grid(spec, path: str):
    """``spec`` with the arms of the grid file ``path`` (one program only)."""
    from acerjax.experiment.ablation import load_grid

    arms = load_grid(path, seeds=spec.seeds)
    static = [a.name for a in arms if a.static]
    if static:
        raise ValueError(
            f"arms {static} change replay_impl: one sweep is one program;"
            " experiments/octopus_study.py runs such a grid as several"
        )
    return dataclasses.replace(spec, arms=tuple(arms))


def sweep_report(result, *, wall_seconds: float, stages: int = 4) -> str:
    """What a finished sweep tells its user: files, verdicts, wall time.

    ``result``: a :class:`~acerjax.experiment.sweep.SweepResult` (of process
    0); the verdicts are given for ``stages`` equal stages of episodes, as a
    markdown table (:func:`acerjax.analysis.claims.verdict_table`).
    """
    from acerjax.analysis.claims import (
        diverged_settings,
        equal_stages,
        stage_stats,
        verdict_note,
        verdict_table,
    )
    from acerjax.analysis.curves import read_curves_csv

    lines = [
        f"curves:  {result.csv_path}",
        f"summary: {result.summary_path}",
        f"figures: {result.figures[0].parent if result.figures else '(none)'}"
        + (f" ({len(result.figures)} PNG files)" if result.figures else ""),
    ]
    rows = read_curves_csv(result.csv_path)
    if rows and "fixed_point" in result.names and len(set(result.names)) > 1:
        episodes = 1 + max(int(r["episode"]) for r in rows)
        stats = stage_stats(rows, equal_stages(episodes, stages))
        diverged = diverged_settings(result.summary_path)
        lines += ["", f"fixed point vs each constant ({verdict_note()}):"]
        lines += [verdict_table(stats, diverged=diverged)]
    resumed = (
        f", resumed after chunk {result.resumed_from}"
        if result.resumed_from is not None
        else ""
    )
    lines += [
        "",
        f"wall time {_duration(wall_seconds)} ({result.chunks_run} chunks run"
        f"{resumed}; sweep {_duration(result.wall_seconds)})",
    ]
    if result.stopped_by_request:
        from acerjax.experiment.runner import EXIT_STOPPED

        lines += [
            "stopped by a signal: the chunk in flight was saved; run the same "
            f"command again to go on (exit status {EXIT_STOPPED})"
        ]
    return "\n".join(lines)


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.1f} min"
