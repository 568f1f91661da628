"""Rendering of octopus-arm states (PNG) and rollouts (GIF)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image

from acerjax.envs.octopus import OctopusArm, constants, physics_step
from acerjax.envs.octopus.render import render_frame, save_gif, save_png


def _check_nontrivial(image: Image.Image):
    pixels = np.asarray(image.convert("RGB"))
    assert pixels.std() > 5  # not a blank canvas
    # Arm (blue compartments, orange tip) and the red goal marker are drawn.
    colours = {tuple(c) for c in pixels.reshape(-1, 3)[::7]}
    assert len(colours) > 10


def test_png_is_a_valid_image(tmp_path):
    env = OctopusArm()
    _, state = env.reset(jax.random.key(0), env.default_params)
    path = save_png(tmp_path / "arm.png", state.positions, state.goal, title="start")
    with Image.open(path) as image:
        image.verify()
    with Image.open(path) as image:
        assert image.format == "PNG" and image.size == (500, 500)
        _check_nontrivial(image)


def test_frame_shows_the_goal():
    pos = constants.INITIAL_POSITIONS
    with_goal = render_frame(pos, [5.0, 5.0])
    without = render_frame(pos, None)
    assert with_goal.shape == without.shape and with_goal.dtype == np.uint8
    changed = np.any(with_goal != without, axis=-1)
    red = (
        (with_goal[..., 0] > 180) & (with_goal[..., 1] < 80) & (with_goal[..., 2] < 80)
    )
    assert changed.sum() > 20 and (red & changed).sum() > 10


def test_gif_of_a_rollout(tmp_path):
    params = OctopusArm().default_params
    pos = jnp.asarray(constants.INITIAL_POSITIONS, jnp.float32)
    vel = jnp.zeros_like(pos)
    frames = [pos]
    step = jax.jit(physics_step)
    for _ in range(5):
        pos, vel = step(params, pos, vel, params.action_table[0])
        frames.append(pos)
    path = save_gif(tmp_path / "rollout.gif", np.stack(frames), [8.0, 2.0], fps=5)
    with Image.open(path) as image:
        assert image.format == "GIF"
        assert image.n_frames == 6
        image.seek(5)
        _check_nontrivial(image)
        last = np.asarray(image.convert("RGB"))
        image.seek(0)
        first = np.asarray(image.convert("RGB"))
    assert np.any(first != last)  # the arm moved between frames
