"""Kernel counts and listings of a compiled loop body (acerjax.profiling)."""

import jax
import jax.numpy as jnp

from acerjax.profiling import loop_body_kernels, loop_body_listing, main


def _hlo():
    def body(c, _):
        return jnp.tanh(c @ c.T) * 2 + jnp.sum(c), None

    def f(x):
        return jax.lax.scan(body, x, None, 4)[0]

    return jax.jit(f).lower(jnp.ones((3, 3))).compile().as_text()


def test_listing_agrees_with_counts(tmp_path, capsys):
    text = _hlo()
    counts = loop_body_kernels(text)
    listing = loop_body_listing(text)
    assert len(listing) == sum(counts.values()) >= 2
    assert {op for op, _, _ in listing} == set(counts)
    assert all(shape and name for _, shape, name in listing)
    path = tmp_path / "f.hlo.txt"
    path.write_text(text)
    main([str(path)])
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith(f"# {path}: total={len(listing)}")
    assert len(out) == len(listing) + 1


def test_no_loop_gives_nothing():
    text = jax.jit(jnp.sin).lower(jnp.ones(3)).compile().as_text()
    assert loop_body_listing(text) == [] and not loop_body_kernels(text)
