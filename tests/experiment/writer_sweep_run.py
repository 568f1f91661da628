"""A tiny sweep with both metric writers, killable mid-write (run as a subprocess).

    python writer_sweep_run.py --out DIR [--die-in-write N]

Runs the toy sweep of :func:`toy_spec` into ``DIR`` with a TensorBoard writer
(``DIR/tb``) and a W&B writer (project ``acerjax-test``; the caller sets
``WANDB_MODE=offline``). ``--die-in-write N`` SIGKILLs the process while the
writers log chunk ``N``: W&B has logged the whole chunk (its run finished, as
a wandb service outliving its parent would), TensorBoard one learner's points
and a torn record. Rerunning without the flag resumes.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib
import signal
import sys

import jax

_TESTS = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(_TESTS / "acer"))
jax.config.update(
    "jax_compilation_cache_dir",
    os.environ.get("ACERJAX_JAX_CACHE", str(_TESTS.parent / ".jax_cache")),
)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

from acer_toy_setup import toy_config  # noqa: E402

from acerjax.experiment.sweep import SweepSpec, run_sweep  # noqa: E402
from acerjax.experiment.tb_writer import EVENT_FILE, TensorBoardWriter  # noqa: E402
from acerjax.experiment.wandb_writer import WandbWriter  # noqa: E402

PROJECT = "acerjax-test"


def toy_spec() -> SweepSpec:
    """2 settings × 2 seeds, 4 episodes each: four chunks of 100 steps.

    Every chunk is checkpointed (where the sweep has a wall-clock cadence, it
    is set to 0), so the kill in chunk ``N`` falls after checkpoint ``N``.
    """
    fields = {f.name for f in dataclasses.fields(SweepSpec)}
    cadence = {"checkpoint_every_s": 0.0} if "checkpoint_every_s" in fields else {}
    return SweepSpec(
        name="toy",
        config=toy_config(True, comp_steps=2, max_episodes=40),
        constants=(1e-2,),
        seeds=2,
        episodes=4,
        env_steps=3000,
        chunk_steps=100,
        **cadence,
    )


def writers(out: pathlib.Path) -> list:
    # W&B first: at the kill it has logged the chunk that TensorBoard tears.
    return [
        WandbWriter(PROJECT, out_dir=out, name="toy"),
        TensorBoardWriter(out / "tb"),
    ]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=pathlib.Path, required=True)
    parser.add_argument("--die-in-write", type=int, default=None)
    args = parser.parse_args(argv)
    wandb_writer, tb_writer = ws = writers(args.out)
    tb_write = tb_writer.write

    def write_then_maybe_die(chunk, rows, throughput):
        if chunk != args.die_in_write:
            return tb_write(chunk, rows, throughput)
        wandb_writer.close()
        first = rows[0]
        tb_write(chunk, [r for r in rows if r["seed"] == first["seed"]][:1], None)
        run = tb_writer.log_dir / first["setting"] / f"seed{1 - first['seed']}"
        with open(run / EVENT_FILE, "ab") as f:
            f.write(b"\x40\x00\x00\x00\x00\x00\x00\x00\x01\x02")  # a torn record
        sys.stdout.flush()
        os.kill(os.getpid(), signal.SIGKILL)

    tb_writer.write = write_then_maybe_die
    result = run_sweep(toy_spec(), args.out, progress=False, smooth=1, writers=ws)
    print(f"resumed_from={result.resumed_from} chunks_run={result.chunks_run}")


if __name__ == "__main__":
    main()
