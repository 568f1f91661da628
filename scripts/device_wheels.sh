#!/usr/bin/env bash
# Download into .whl/ the wheels the GPU machine needs to run MuJoCo/MJX/Brax.
# (The half-cheetah needs mujoco and mujoco-mjx only; brax is for the peers.)
#
# The GPU image has Python 3.12 with jax/jaxlib (GPU), flax, optax,
# orbax-checkpoint, chex, numpy, scipy and matplotlib, and so also what those
# require (absl-py, etils[epath,epy], pyyaml, protobuf, msgpack, packaging,
# pillow, typing-extensions, rich, ...). It lacks mujoco, mujoco-mjx, brax and
# the rest of their requirements, listed below with the versions tested in our
# .venv. Never add jax, jaxlib, numpy, flax or optax here: a wheel in .whl/
# shadows the image's GPU build (scripts/device_setup.sh puts .whl/ first).
#
# Not here: warp-lang (MJX's impl="warp"; mujoco-mjx[warp] pins 1.18.0). Its
# manylinux wheel is 149 MB (warp.so alone 110 MB compressed), more than the
# 64 MiB a device call can carry, so the GPU benchmark skips impl="warp".
#
# Usage (from the repo root, with network): bash scripts/device_wheels.sh
# It replaces .whl/ (git-ignored), then checks that every Requires-Dist of
# every wheel is either in .whl/ or provided by the image.
set -euo pipefail

PYTHON=${PYTHON:-python3}
DEST=.whl

WHEELS=(
  # physics and the RL environments
  mujoco==3.17.0
  mujoco-mjx==3.17.0
  brax==0.14.2
  # mujoco
  glfw==2.11.1
  pyopengl==3.1.10
  websockets==17.4
  # mujoco-mjx
  trimesh==5.2.4
  # brax (flask & co. serve brax's HTML viewer; never imported by acerjax,
  # but shipped so the wheels' declared requirements are complete)
  jaxopt==0.8.5
  ml-collections==1.1.0
  tensorboardx==2.6.5
  flask==3.1.3
  flask-cors==6.0.5
  werkzeug==3.1.9
  blinker==1.9.0
  click==8.5.1
  itsdangerous==2.2.0
  jinja2==3.1.6
  markupsafe==3.0.4
  # acerjax itself
  tqdm==4.70.1
)

# Provided by the image (directly or as requirements of jax/flax/optax/orbax/
# chex/matplotlib); names normalised as in PEP 503.
IMAGE_HAS="jax jaxlib numpy scipy flax optax orbax-checkpoint chex matplotlib
pillow absl-py etils pyyaml protobuf msgpack packaging typing-extensions
importlib-resources fsspec zipp rich colorama"

rm -rf "$DEST"
mkdir -p "$DEST"
for wheel in "${WHEELS[@]}"; do
  "$PYTHON" -m pip download -q --no-deps --only-binary=:all: \
    --python-version 3.12 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
    --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
    --platform manylinux1_x86_64 \
    -d "$DEST" "$wheel"
done

# Check: one wheel per package, and every requirement is met by .whl/ or the
# image (markers evaluated for CPython 3.12 on Linux, extras ignored).
DEST="$DEST" IMAGE_HAS="$IMAGE_HAS" "$PYTHON" - <<'PY'
import os, pathlib, re, sys, zipfile

from packaging.markers import default_environment
from packaging.requirements import Requirement

def norm(name):
    return re.sub(r"[-_.]+", "-", name).lower()

env = default_environment() | {"python_version": "3.12", "python_full_version": "3.12.0",
                               "sys_platform": "linux", "platform_system": "Linux",
                               "implementation_name": "cpython", "extra": ""}
have, requires = {}, {}
for whl in sorted(pathlib.Path(os.environ["DEST"]).glob("*.whl")):
    with zipfile.ZipFile(whl) as z:
        meta = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        lines = z.read(meta).decode().splitlines()
    name = norm(next(l.split(":", 1)[1].strip() for l in lines if l.startswith("Name:")))
    if name in have:
        sys.exit(f"two wheels for {name}: {have[name]}, {whl.name}")
    have[name] = whl.name
    reqs = [Requirement(l.split(":", 1)[1]) for l in lines if l.startswith("Requires-Dist:")]
    requires[name] = {norm(r.name) for r in reqs if r.marker is None or r.marker.evaluate(env)}
image = {norm(n) for n in os.environ["IMAGE_HAS"].split()}
missing = {r: n for n, rs in requires.items() for r in rs if r not in have and r not in image}
if missing:
    sys.exit(f"requirements neither in .whl/ nor in the image: {missing}")
shadow = sorted(set(have) & {"jax", "jaxlib", "numpy", "flax", "optax"})
if shadow:
    sys.exit(f"these would shadow the image's GPU stack: {shadow}")
total = sum(pathlib.Path(os.environ["DEST"], f).stat().st_size for f in have.values())
print(f"{len(have)} wheels, {total / 2**20:.1f} MiB, requirements closed")
PY
ls -l "$DEST"
