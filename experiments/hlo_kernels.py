"""Kernel counts of a compiled loop body, read from optimized HLO text.

On a GPU a step of tiny MLPs costs about one launch per kernel whatever the
batch, so the number of kernels in the compiled body of a sequential
``lax.scan`` says more about its time than its FLOPs. These helpers read
``jit(f).lower(...).compile().as_text()`` and count, in the body of its
largest ``while`` loop, the instructions that run as kernels (fusions,
library calls such as cuBLAS gemms, copies, nested loops, …). The count is
the compiler's, so it changes with the compiler version; use it to compare
builds compiled by one version. ``experiments/gpu_kernels.py`` uses them.

    python experiments/hlo_kernels.py FILE.hlo.txt   # list a dumped loop body
"""

from __future__ import annotations

import collections
import re

# Instructions that never launch a kernel of their own.
_FREE = frozenset(
    {
        "parameter",
        "constant",
        "get-tuple-element",
        "tuple",
        "bitcast",
        "after-all",
        "partition-id",
        "replica-id",
        "opt-barrier",
    }
)
_COMPUTATION = re.compile(r"^(?:ENTRY )?%?([\w.\-]+) .*\{\s*$")
_INSTRUCTION = re.compile(r"^\s*(?:ROOT )?%?[\w.\-]+ = .*?\b([a-z][\w\-]*)\(")
_WHILE_BODY = re.compile(r"\bwhile\(.*\bbody=%?([\w.\-]+)")


def _computations(hlo_text: str) -> dict[str, list[str]]:
    """Top-level computations of an HLO module: name -> instruction lines."""
    comps: dict[str, list[str]] = {}
    name = None
    for line in hlo_text.splitlines():
        match = _COMPUTATION.match(line)
        if match and not line.startswith(" "):
            name = match.group(1)
            comps[name] = []
        elif line.startswith("}"):
            name = None
        elif name is not None:
            comps[name].append(line)
    return comps


def _largest_body(comps: dict[str, list[str]]) -> list[str]:
    bodies = {
        m.group(1)
        for lines in comps.values()
        for line in lines
        if (m := _WHILE_BODY.search(line))
    }
    kernels = {
        body: [
            line
            for line in comps.get(body, [])
            if (m := _INSTRUCTION.match(line)) and m.group(1) not in _FREE
        ]
        for body in bodies
    }
    return max(kernels.values(), key=len, default=[])


_NAMED = re.compile(r"^\s*(?:ROOT )?%?([\w.\-]+) = (.+?) ([a-z][\w\-]*)\(")


def loop_body_listing(hlo_text: str) -> list[tuple[str, str, str]]:
    """The kernels of the largest ``while`` body, in program order.

    Returns:
      ``[(opcode, result shape, instruction name), …]``, e.g.
      ``("fusion", "f32[50,2,42]{2,1,0}", "loop_reduce_fusion.3")``: the
      names say what XLA fused (on a GPU ``…_fusion`` kinds, Triton gemms,
      ``copy`` for layout changes), which is where a launch-bound step's
      time goes.
    """
    out = []
    for line in _largest_body(_computations(hlo_text)):
        if m := _NAMED.match(line):
            out.append((m.group(3), m.group(2), m.group(1)))
    return out


def loop_body_kernels(hlo_text: str) -> collections.Counter:
    """Opcode counts of the kernels in the largest ``while`` body.

    Args:
      hlo_text: ``jax.jit(f).lower(...).compile().as_text()``.

    Returns:
      A ``Counter`` opcode -> count (``fusion``, ``custom-call``, ``copy``, …)
      over the body with the most instructions; empty if there is no loop.
      Nested loops inside the body count as one ``while`` each.

    Example:
      >>> import jax, jax.numpy as jnp
      >>> def f(x):
      ...   return jax.lax.scan(lambda c, _: (jnp.sin(c) * 2, None), x, None, 8)[0]
      >>> text = jax.jit(f).lower(jnp.ones(3)).compile().as_text()
      >>> sum(loop_body_kernels(text).values()) >= 1
      True
    """
    counts = collections.Counter()
    for line in _largest_body(_computations(hlo_text)):
        counts[_INSTRUCTION.match(line).group(1)] += 1
    return counts


def kernel_summary(counts: collections.Counter) -> str:
    """``"total=N (fusion=a custom-call=b …)"`` for printing."""
    parts = " ".join(f"{k}={v}" for k, v in counts.most_common())
    return f"total={sum(counts.values())} ({parts})"


def main(argv: list[str] | None = None) -> None:
    """``python experiments/hlo_kernels.py FILE.hlo.txt``: list a loop body."""
    import argparse

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("hlo", nargs="+", help="optimized HLO text files")
    args = parser.parse_args(argv)
    for path in args.hlo:
        with open(path) as f:
            text = f.read()
        print(f"# {path}: {kernel_summary(loop_body_kernels(text))}")
        for opcode, shape, name in loop_body_listing(text):
            print(f"{opcode:12s} {shape:40s} {name}")


if __name__ == "__main__":
    main()
