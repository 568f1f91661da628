"""Session-wide test settings.

JAX's persistent compilation cache makes a second CI run (and each test
process after the first) skip most XLA compiles; tests share compiled
functions through module/session fixtures on top of that.
"""

import os
import pathlib
import sys
import tempfile

# jax's CUDA plugin (test extra, for the deviceless H100 compiles) checks at
# start-up that cuDNN, cuBLAS, ... load; compiling needs none of them, and a
# CPU machine has none, so the check would disable the plugin.
os.environ.setdefault("JAX_SKIP_CUDA_CONSTRAINTS_CHECK", "1")


def _import_jax_without_cuda_stub_notes():
    """``import jax``, minus the CUDA plugin's C++ start-up notes on fd 2.

    With the test extra's CUDA plugin, loading jaxlib's GPU modules on a
    machine without a driver logs "Could not find cuda drivers" from C++
    (absl, before any Python logging, no flag to lower it) three times per
    process. Those lines are dropped; anything else printed is kept.
    """
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            import jax  # noqa: F401
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            lines = tmp.read().decode(errors="replace").splitlines(keepends=True)
            noise = ("cudart_stub.cc", "before absl::InitializeLog() is called")
            sys.stderr.write(
                "".join(x for x in lines if not any(n in x for n in noise))
            )


_import_jax_without_cuda_stub_notes()
import jax  # noqa: E402

_CACHE = os.environ.get(
    "ACERJAX_JAX_CACHE", str(pathlib.Path(__file__).resolve().parents[1] / ".jax_cache")
)
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
