"""Fused (Pallas) vs XLA octopus control step: time per control step, side by side.

    python experiments/bench_fused_octopus.py --json $OUT/bench_fused_octopus.json
    python experiments/bench_fused_octopus.py --batches 64 --dtypes float32 --steps 5
    JAX_PLATFORMS=cpu python experiments/bench_fused_octopus.py \\
        --deviceless experiments/gpu_targets/h100_sxm.txtpb --batches 64

Each row: ``--steps`` chained calls of one compiled control step of ``batch``
arms (fixed random activations), dispatched asynchronously and synchronised
once, best of ``--repeats``; ``us_per_step`` = time / steps. The XLA reference
is ``vmap(physics_step)`` (default ``substep_unroll``); the fused kernel is
``vmap(octopus_step)`` with its default launch settings and, at the batches of
``--sweep-batches``, the settings of ``--sweep`` (``block_arms x num_warps``).
Every fused row also records ``max_err_one_step``: its first control step against
the XLA one from the same state (float64: round-off; float32: rounding
amplified by the pressure law, up to ~1e-2). Rows are written to the JSON file
as they are measured; no row is started after ``--deadline-s``.

``--deviceless TARGET`` compiles the fused step for a CUDA target-config file
without a GPU (as ``experiments/gpu_kernels.py`` does) and records the kernels
of the compiled program instead of timing.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import functools
import json
import os
import pathlib
import platform
import re
import sys
import time

# Deviceless compiles on a machine without CUDA libraries: the CUDA
# plugin's start-up check of cuDNN/cuBLAS would disable it, and compiling
# needs neither.
os.environ.setdefault("JAX_SKIP_CUDA_CONSTRAINTS_CHECK", "1")

import jax
import jax.numpy as jnp
import numpy as np

from acerjax.envs.octopus import OctopusArm, constants, physics_step
from acerjax.kernels.octopus_step import octopus_step, work_per_step

# Card peaks for the achieved-rate columns (H100 SXM, dense, no tensor cores).
PEAKS = {"float32_flops": 67e12, "float64_flops": 34e12, "hbm_bytes": 3.35e12}


def _x64(dtype: str):
    return jax.enable_x64(True) if dtype == "float64" else contextlib.nullcontext()


def _inputs(batch: int, dtype: str):
    """A batch of arms bent by random held activations: ``pos, vel, act``."""
    rng = np.random.default_rng(0)
    pos = np.broadcast_to(constants.INITIAL_POSITIONS, (batch, 22, 2)).copy()
    free = constants.FREE_MASK.reshape(-1)
    pos[:, free] += rng.normal(0, 0.02, (batch, 20, 2))
    vel = rng.normal(0, 0.01, (batch, 22, 2))
    act = rng.uniform(0, 1, (batch, 30))
    return tuple(jnp.asarray(a, dtype) for a in (pos, vel, act))


def _steppers(block_arms: int | None, num_warps: int | None):
    if block_arms is None:
        return physics_step
    # interpret: default (off a GPU the kernel runs interpreted, for smoke tests)
    return functools.partial(octopus_step, block_arms=block_arms, num_warps=num_warps)


_REFERENCE: dict[tuple[int, str], tuple[np.ndarray, np.ndarray]] = {}


def time_row(impl, batch, dtype, steps, repeats, launch=(None, None)):
    """One timed row (``impl`` "xla" or "fused"; ``launch``: the fused kernel's
    ``(block_arms, num_warps)``).

    ``steps`` chained calls of the compiled one-step function, dispatched
    asynchronously and synchronised once: the device time per control step
    whenever a step takes longer than its dispatch (~10 µs).
    """
    with _x64(dtype):
        params = OctopusArm().default_params
        pos, vel, act = _inputs(batch, dtype)
        step = jax.jit(jax.vmap(_steppers(*launch), in_axes=(None, 0, 0, 0)))
        t0 = time.perf_counter()
        compiled = step.lower(params, pos, vel, act).compile()
        compile_s = time.perf_counter() - t0
        one = jax.block_until_ready(compiled(params, pos, vel, act))  # warm-up
        times = []
        for _ in range(repeats):
            p, v = pos, vel
            t0 = time.perf_counter()
            for _ in range(steps):
                p, v = compiled(params, p, v, act)
            jax.block_until_ready((p, v))
            times.append(time.perf_counter() - t0)
        block_arms, num_warps = launch
        row = dict(
            impl=impl,
            dtype=dtype,
            batch=batch,
            steps=steps,
            block_arms=block_arms,
            num_warps=num_warps,
            compile_s=round(compile_s, 2),
            us_per_step=min(times) / steps * 1e6,
        )
        row["steps_per_s"] = batch / (row["us_per_step"] * 1e-6)
        one = tuple(np.asarray(a) for a in one)
        if impl == "xla":
            _REFERENCE[batch, dtype] = one
        elif (batch, dtype) in _REFERENCE:
            # The first control step against XLA's from the same state.
            row["max_err_one_step"] = float(
                max(
                    np.abs(a - b).max()
                    for a, b in zip(one, _REFERENCE[batch, dtype], strict=True)
                )
            )
        if impl == "fused":
            work = work_per_step(batch, jnp.dtype(dtype))
            seconds = row["us_per_step"] * 1e-6
            row["flops_per_s"] = work["flops"] / seconds
            row["bytes_per_s"] = work["bytes"] / seconds
            row["flops_of_peak"] = row["flops_per_s"] / PEAKS[f"{dtype}_flops"]
            row["bytes_of_peak"] = row["bytes_per_s"] / PEAKS["hbm_bytes"]
    return row


def deviceless_row(target: str, batch: int, dtype: str) -> dict:
    """Kernels of the fused control step compiled for ``target`` (no GPU)."""
    from gpu_kernels import target_device  # a sibling script: imported on use

    device = target_device(target)
    sharding = jax.sharding.SingleDeviceSharding(device)
    with _x64(dtype):
        # Concrete values only off the target device (nothing can run on it).
        params = OctopusArm().default_params
        step = functools.partial(octopus_step, params, interpret=False)
        shapes = [
            jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=sharding)
            for a in _inputs(batch, dtype)
        ]
        t0 = time.perf_counter()
        with jax.default_device(device):
            text = jax.jit(jax.vmap(step)).lower(*shapes).compile().as_text()
        compile_s = time.perf_counter() - t0
    return dict(
        impl="fused",
        dtype=dtype,
        batch=batch,
        target=pathlib.Path(target).name,
        compile_s=round(compile_s, 2),
        triton_kernels=len(
            re.findall(r'custom_call_target="__gpu\$xla\.gpu\.triton"', text)
        ),
        fusions=len(re.findall(r"\bfusion\(", text)),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    # The target batch first: a run cut short by the deadline still has it.
    parser.add_argument("--batches", type=int, nargs="+", default=[64, 1, 4096, 8, 512])
    parser.add_argument(
        "--dtypes",
        nargs="+",
        default=["float32", "float64"],
        choices=["float32", "float64"],
    )
    parser.add_argument("--steps", type=int, default=20, help="control steps per call")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--sweep",
        default="1x1,1x8",
        help="extra fused launch settings: block_arms x num_warps, comma-separated",
    )
    parser.add_argument("--sweep-batches", type=int, nargs="*", default=[64, 4096])
    parser.add_argument("--deadline-s", type=float, default=270.0)
    parser.add_argument("--deviceless", default=None, help="CUDA target-config file")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()

    start = time.perf_counter()
    results = {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "jax": jax.__version__,
        "host": platform.node(),
        "backend": jax.default_backend(),
        "device": jax.devices()[0].device_kind,
        "command": " ".join(
            ["python", "experiments/bench_fused_octopus.py"] + sys.argv[1:]
        ),
        "rows": [],
    }

    def record(row):
        results["rows"].append(row)
        print(json.dumps(row), flush=True)
        if args.json:
            pathlib.Path(args.json).write_text(json.dumps(results, indent=1))

    def setting(text):  # "BxW"
        block_arms, num_warps = (int(v) for v in text.split("x"))
        return block_arms, num_warps

    default = (1, 4)
    sweep = [setting(s) for s in args.sweep.split(",") if s]
    for batch in args.batches:
        for dtype in args.dtypes:
            if args.deviceless:
                record(deviceless_row(args.deviceless, batch, dtype))
                continue
            settings = [default] + (sweep if batch in args.sweep_batches else [])
            jobs = [("xla", (None, None))] + [("fused", s) for s in settings]
            for impl, launch in jobs:
                if time.perf_counter() - start > args.deadline_s:
                    print(f"# deadline: skipped {impl} {dtype} batch {batch}")
                    continue
                try:
                    row = time_row(impl, batch, dtype, args.steps, args.repeats, launch)
                except Exception as err:  # a launch setting may not compile
                    row = dict(
                        impl=impl,
                        dtype=dtype,
                        batch=batch,
                        launch=launch,
                        error=str(err).splitlines()[0][:300],
                    )
                record(row)
    results["wall_s"] = time.perf_counter() - start
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
