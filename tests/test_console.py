"""A JAX program using acerjax starts without the CUDA plugin's traceback.

The test extra installs jax's CUDA plugin (deviceless H100 compiles); on a
machine without an NVIDIA driver its start-up check used to print "Jax
plugin configuration error ... Unable to load CUDA" on every run.
"""

import os
import pathlib
import subprocess
import sys

REPO = pathlib.Path(__file__).resolve().parents[1]


def test_importing_acerjax_then_using_jax_prints_no_plugin_traceback():
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("JAX_PLATFORMS", "JAX_SKIP_CUDA_CONSTRAINTS_CHECK")
    }
    env["PYTHONPATH"] = str(REPO)
    run = subprocess.run(
        [sys.executable, "-c", "import acerjax, jax; print(jax.devices()[0].platform)"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr
    assert "Jax plugin configuration error" not in run.stderr
    assert "Traceback" not in run.stderr
