"""Fused Pallas kernels beside the readable XLA reference paths.

Each kernel implements a plain-JAX function of the library (the
specification people read) and is tested against it: on a CPU in Pallas
interpret mode, and by a deviceless compile for the H100 target.
"""
