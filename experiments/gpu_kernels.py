"""Deviceless XLA:GPU compilation of the replay step, with its kernel counts.

XLA can compile for a CUDA target it does not have ("deviceless" ahead-of-time
compilation): ``jax.experimental.topologies.get_topology_desc`` builds a
device from a target description (``gpu_targets/h100_sxm.txtpb``), and
``jit(f).lower(shapes on that device).compile()`` runs XLA:GPU's whole
pipeline (fusion, layout assignment, gemm rewrites, copy insertion,
scheduling) on this machine's CPU. The optimized HLO is what the card would
run, except that gemm tiles are not autotuned. This script compiles
:mod:`experiments.bench_replay`'s scans that way and prints the kernels of the
compiled scan body (:mod:`experiments.hlo_kernels`; the replay step's window
loops count as one ``while`` each). It measures no time, and its counts are
the installed compiler's.

Needs the CUDA plugin of the installed jax (no GPU, no CUDA driver)::

    pip install "jax-cuda12-plugin==$(python -c 'import jax; print(jax.__version__)')"
    JAX_PLATFORMS=cpu python experiments/gpu_kernels.py --learners 1,50 \
        --json out.json --dump hlo/

``--target cpu`` compiles for this machine's CPU instead (what the tests run).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import re
import shutil
import subprocess
import tempfile

# Deviceless compiles on a machine without CUDA libraries: the CUDA
# plugin's start-up check of cuDNN/cuBLAS would disable it, and compiling
# needs neither.
os.environ.setdefault("JAX_SKIP_CUDA_CONSTRAINTS_CHECK", "1")

import jax

# Both sit beside this script (experiments/ is on a script's path).
from bench_replay import PRESETS, make_benchmarks
from hlo_kernels import kernel_summary, loop_body_kernels, loop_body_listing

from acerjax.acer.replay_step import WINDOW_BLOCK

H100 = pathlib.Path(__file__).parent / "gpu_targets" / "h100_sxm.txtpb"


def target_device(target: str) -> jax.Device:
    """The device to compile for: ``"cpu"``, or a CUDA target-config file."""
    if target == "cpu":
        return jax.devices("cpu")[0]
    from jax.experimental import topologies

    config = pathlib.Path(target).read_text()
    topology = topologies.get_topology_desc(
        platform="cuda", target_config=config, topology="1x1x1"
    )
    return topology.devices[0]


def on_device(tree, device: jax.Device):
    """``tree``'s arrays as shapes placed on ``device`` (nothing is copied)."""
    sharding = jax.sharding.SingleDeviceSharding(device)
    return jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding), tree
    )


def compiled_hlo(fn, inputs, device: jax.Device) -> str:
    """Optimized HLO text of ``fn`` compiled for ``device`` at ``inputs``' shapes."""
    return fn.lower(*on_device(inputs, device)).compile().as_text()


_PTXAS_FUNCTION = re.compile(r"Function properties for (\S+)")
_PTXAS_FRAME = re.compile(
    r"(\d+) bytes stack frame, (\d+) bytes spill stores, (\d+) bytes spill loads"
)
_PTXAS_USED = re.compile(r"Used (\d+) registers(?:.*?(\d+) bytes smem)?")


def ptxas_path() -> str:
    """``ptxas`` of the CUDA compiler wheel (``nvidia-cuda-nvcc-cu12``), or PATH's."""
    try:
        import nvidia.cuda_nvcc as nvcc

        candidate = pathlib.Path(next(iter(nvcc.__path__))) / "bin" / "ptxas"
        if candidate.exists():
            return str(candidate)
    except ImportError:
        pass
    found = shutil.which("ptxas")
    if found is None:
        raise FileNotFoundError("ptxas: pip install nvidia-cuda-nvcc-cu12")
    return found


def kernel_resources(
    fn, inputs, device: jax.Device, arch: str = "sm_90a"
) -> tuple[dict, str]:
    """Registers, stack and spills of every GPU kernel of ``fn``, by name.

    Compiles ``fn`` for ``device`` with XLA's dump switched on, then runs
    ``ptxas -v`` on the PTX XLA wrote (the card's own assembler would
    report the same for this architecture). Returns ``({kernel: {"registers",
    "stack_bytes", "spill_store_bytes", "spill_load_bytes", "smem_bytes"}},
    optimized HLO text)``.
    """
    with tempfile.TemporaryDirectory() as dump:
        compiled = fn.lower(*on_device(inputs, device)).compile(
            compiler_options={"xla_dump_to": dump}
        )
        report = {}
        for ptx in sorted(pathlib.Path(dump).glob("*.ptx")):
            if not ptx.read_text().strip():
                continue
            out = subprocess.run(
                [ptxas_path(), f"-arch={arch}", "-v", str(ptx), "-o", os.devnull],
                capture_output=True,
                text=True,
                check=True,
            ).stderr
            name = None
            for line in out.splitlines():
                if m := _PTXAS_FUNCTION.search(line):
                    name = m.group(1)
                    report[name] = {}
                elif name and (m := _PTXAS_FRAME.search(line)):
                    stack, stores, loads = (int(x) for x in m.groups())
                    report[name].update(
                        stack_bytes=stack,
                        spill_store_bytes=stores,
                        spill_load_bytes=loads,
                    )
                elif name and (m := _PTXAS_USED.search(line)):
                    report[name].update(
                        registers=int(m.group(1)), smem_bytes=int(m.group(2) or 0)
                    )
    return report, compiled.as_text()


def count_kernels(
    preset: str,
    learners: list[int],
    device: jax.Device,
    *,
    steps: int = 8,
    window_block: int = WINDOW_BLOCK,
    dump: pathlib.Path | None = None,
) -> list[dict]:
    """One row per program (replay step, floor) and learner count.

    Rows: ``{"program", "learners", "kernels", "counts"}``, the number of
    kernels in the scan body and their opcode counts (``kernels`` None and
    an ``error`` if XLA could not compile it for the target). The scan length
    does not change the body, so a short one compiles faster.
    """
    replay_fn, floor_fn, make_inputs = make_benchmarks(
        PRESETS[preset], steps, window_block
    )
    rows = []
    for n in learners:
        inputs = make_inputs(n)
        for name, fn in (("replay", replay_fn), ("floor", floor_fn)):
            try:
                text = compiled_hlo(fn, inputs, device)
            except jax.errors.JaxRuntimeError as err:
                # Without a device XLA cannot autotune; a few gemm shapes
                # then find no tiling. Report the row, go on.
                error = str(err).splitlines()[0]
                rows.append(dict(program=name, learners=n, kernels=None, error=error))
                print(f"# {name} learners={n}: not compiled: {error[:160]}")
                continue
            counts = loop_body_kernels(text)
            rows.append(
                dict(
                    program=name,
                    learners=n,
                    kernels=sum(counts.values()),
                    counts=dict(counts),
                )
            )
            print(f"# {name} learners={n}: {kernel_summary(counts)}", flush=True)
            if dump is not None:
                dump.mkdir(parents=True, exist_ok=True)
                (dump / f"{name}_{n}.hlo.txt").write_text(text)
                listing = "\n".join(" ".join(k) for k in loop_body_listing(text))
                (dump / f"{name}_{n}.kernels.txt").write_text(listing + "\n")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", choices=sorted(PRESETS), default="octopus")
    parser.add_argument("--learners", default="1,50,100")
    parser.add_argument("--steps", type=int, default=8, help="scan length")
    parser.add_argument(
        "--target", default=str(H100), help="CUDA target-config file, or 'cpu'"
    )
    parser.add_argument(
        "--window-block",
        type=int,
        default=WINDOW_BLOCK,
        help="window rows per block (K_max + 1: the whole window, the GPU's default)",
    )
    parser.add_argument("--json", default=None)
    parser.add_argument("--dump", default=None, help="folder: HLO and kernel lists")
    args = parser.parse_args()

    device = target_device(args.target)
    learners = [int(n) for n in args.learners.split(",")]
    print(
        f"# gpu_kernels  target={args.target}  device={device.device_kind}  "
        f"preset={args.preset}  jax={jax.__version__}"
    )
    rows = count_kernels(
        args.preset,
        learners,
        device,
        steps=args.steps,
        window_block=args.window_block,
        dump=pathlib.Path(args.dump) if args.dump else None,
    )
    if args.json:
        meta = dict(
            target=pathlib.Path(args.target).name,
            device=device.device_kind,
            preset=args.preset,
            jax=jax.__version__,
            date=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        )
        pathlib.Path(args.json).write_text(
            json.dumps(dict(meta=meta, rows=rows), indent=2)
        )


if __name__ == "__main__":
    main()
