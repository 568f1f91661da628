"""Session-wide test settings.

JAX's persistent compilation cache makes a second CI run (and each test
process after the first) skip most XLA compiles; tests share compiled
functions through module/session fixtures on top of that.
"""

import os
import pathlib

# jax's CUDA plugin (test extra, for the deviceless H100 compiles) checks at
# start-up that cuDNN, cuBLAS, ... load; compiling needs none of them, and a
# CPU machine has none, so the check would disable the plugin.
os.environ.setdefault("JAX_SKIP_CUDA_CONSTRAINTS_CHECK", "1")

import jax  # noqa: E402

_CACHE = os.environ.get(
    "ACERJAX_JAX_CACHE", str(pathlib.Path(__file__).resolve().parents[1] / ".jax_cache")
)
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
