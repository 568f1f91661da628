"""Drawings of the paper's half-cheetah: a PNG of a state, a GIF of a rollout."""

from __future__ import annotations

import numpy as np
import pytest
from golden import load_sequence
from PIL import Image

from acerjax.envs.paper_cheetah.render import render_frame, save_gif, save_png


@pytest.fixture(scope="module")
def recorded():
    """A recorded rollout with ground contacts: positions [T, 10, 2], standing."""
    seq = load_sequence("smooth_a")
    standing = seq.block("is_standing")[:40] > 0
    return seq.block("pos")[:40], standing


def _colours(pixels: np.ndarray) -> set:
    return {tuple(c) for c in pixels.reshape(-1, 3)[::5]}


def test_png_shows_the_walker_and_the_ground(tmp_path, recorded):
    positions, standing = recorded
    t = int(np.flatnonzero(standing.any(axis=1))[0])  # a step with a paw down
    path = save_png(tmp_path / "cheetah.png", positions[t], standing[t], title="t")
    with Image.open(path) as image:
        image.verify()
    with Image.open(path) as image:
        assert image.format == "PNG" and image.size == (600, 300)
        pixels = np.asarray(image.convert("RGB"))
    assert pixels.std() > 5 and len(_colours(pixels)) > 10
    red = (pixels[..., 0] > 180) & (pixels[..., 1] < 80) & (pixels[..., 2] < 80)
    assert red.sum() > 10  # the standing paw


def test_frame_follows_the_walker():
    # The same pose shifted by whole ground ticks draws the same picture;
    # raised by 0.3 m it does not.
    pose = load_sequence("zero_a").block("pos")[0]
    frame = render_frame(pose)
    assert frame.shape == (240, 480, 3) and frame.dtype == np.uint8
    np.testing.assert_array_equal(render_frame(pose + [5.0, 0.0]), frame)
    assert np.any(render_frame(pose + [0.0, 0.3]) != frame)
    with pytest.raises(ValueError, match=r"positions must be \[10, 2\]"):
        render_frame(pose[:9])


def test_gif_of_a_rollout(tmp_path, recorded):
    positions, standing = recorded
    path = save_gif(tmp_path / "run.gif", positions, standing, stride=4)
    with Image.open(path) as image:
        assert image.format == "GIF" and image.n_frames == 10
        first = np.asarray(image.convert("RGB"))
        image.seek(9)
        last = np.asarray(image.convert("RGB"))
    assert first.std() > 5 and np.any(first != last)
