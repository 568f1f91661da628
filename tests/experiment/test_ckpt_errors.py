"""Corrupt, partial and foreign checkpoints are refused with a clear message."""

import json
import pathlib
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
import pytest

from acerjax.experiment import (
    CheckpointError,
    CheckpointStore,
    restore_checkpoint,
    save_checkpoint,
)
from acerjax.experiment import checkpoint as ckpt_module

CONFIG = {"lr": 0.1, "env": "pendulum"}


def _tree():
    # A float array big enough that orbax stores its bytes in a file of their
    # own, so the test can flip a byte inside the array data.
    key_a, key_b = jax.random.split(jax.random.key(0))
    return {
        "buffer": jax.random.normal(key_a, (256, 16)),
        "key": key_b,
        "step": jnp.asarray(5, jnp.int32),
    }


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    tree = _tree()
    path = save_checkpoint(tmp_path_factory.mktemp("ok") / "ckpt", tree, config=CONFIG)
    return path, tree


@pytest.fixture
def copy(pristine, tmp_path):
    path, tree = pristine
    dst = tmp_path / "ckpt"
    shutil.copytree(path, dst)
    return dst, tree


def _manifest_file(path: pathlib.Path) -> pathlib.Path:
    # orbax's JSON item: one file in the item's directory.
    (found,) = [
        f for f in (path / ckpt_module.MANIFEST).iterdir() if f.name == "metadata"
    ]
    return found


def _largest_array_file(path: pathlib.Path) -> pathlib.Path:
    files = [f for f in (path / ckpt_module.STATE).rglob("*") if f.is_file()]
    return max(files, key=lambda f: f.stat().st_size)


def test_pristine_copy_restores(copy):
    # The baseline for the tests below: the copy itself is fine.
    path, tree = copy
    back = restore_checkpoint(path, tree, config=CONFIG)
    np.testing.assert_array_equal(back["buffer"], tree["buffer"])


def test_flipped_byte_in_array_data_is_refused(copy):
    path, tree = copy
    data_file = _largest_array_file(path)
    raw = bytearray(data_file.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    data_file.write_bytes(bytes(raw))
    # orbax itself reads this file without complaint (the bytes are stored
    # raw); only the manifest's checksum notices.
    with pytest.raises(CheckpointError, match=r"corrupt checkpoint .*sha256"):
        restore_checkpoint(path, tree, config=CONFIG)


# orbax's failed read leaves an asyncio callback on a closed event loop; that
# is orbax's own noise, not something this test checks.
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_deleted_array_file_is_refused(copy):
    path, tree = copy
    _largest_array_file(path).unlink()
    with pytest.raises(CheckpointError, match="corrupt checkpoint .*orbax could not"):
        restore_checkpoint(path, tree, config=CONFIG)


def test_missing_state_dir_is_refused(copy):
    path, tree = copy
    shutil.rmtree(path / ckpt_module.STATE)
    with pytest.raises(CheckpointError, match="corrupt checkpoint .*state/ is missing"):
        restore_checkpoint(path, tree, config=CONFIG)


def test_garbled_manifest_is_refused(copy):
    path, tree = copy
    _manifest_file(path).write_text('{"format": "acerjax-check')
    with pytest.raises(CheckpointError, match="corrupt checkpoint .*bad manifest"):
        restore_checkpoint(path, tree, config=CONFIG)


def test_tampered_manifest_dtype_is_refused(copy):
    path, tree = copy
    manifest = json.loads(_manifest_file(path).read_text())
    entry = next(e for e in manifest["leaves"] if e["path"] == "['step']")
    entry["stored_dtype"] = "uint32"  # a manifest that lies about the data
    _manifest_file(path).write_text(json.dumps(manifest))
    with pytest.raises(CheckpointError, match=r"leaf 2 \['step'\] was read as int32"):
        restore_checkpoint(path, tree, config=CONFIG)


def test_checkpoint_without_manifest_is_partial(copy):
    path, tree = copy
    shutil.rmtree(path / ckpt_module.MANIFEST)
    with pytest.raises(CheckpointError, match="partial checkpoint .*manifest/"):
        restore_checkpoint(path, tree, config=CONFIG)


def test_missing_checkpoint_is_refused(tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint at"):
        restore_checkpoint(tmp_path / "nope", {"x": jnp.ones(1)}, config=CONFIG)


def test_fingerprint_mismatch_names_the_fields(copy):
    path, tree = copy
    other = {"lr": 0.2, "env": "pendulum", "gamma": 0.99}
    with pytest.raises(CheckpointError) as info:
        restore_checkpoint(path, tree, config=other)
    message = str(info.value)
    assert "different configuration" in message
    assert "lr: 0.1 -> 0.2" in message
    assert "gamma: '<missing>' -> 0.99" in message
    assert "env" not in message.split("differing fields:")[1]


def test_structure_mismatch_names_the_leaf(copy):
    path, tree = copy
    wider = dict(tree, buffer=jnp.zeros((256, 32)))
    with pytest.raises(
        CheckpointError, match=r"leaf 0 is \['buffer'\] float32\[256, 16\]"
    ):
        restore_checkpoint(path, wider, config=CONFIG)
    more = dict(tree, extra=jnp.zeros(()))
    with pytest.raises(CheckpointError, match="does not match the expected pytree"):
        restore_checkpoint(path, more, config=CONFIG)
    as_int = dict(tree, buffer=jnp.zeros((256, 16), jnp.int32))
    with pytest.raises(CheckpointError, match="float32.* int32"):
        restore_checkpoint(path, as_int, config=CONFIG)


def test_save_refuses_to_overwrite(pristine):
    path, tree = pristine
    with pytest.raises(CheckpointError, match="already exists"):
        save_checkpoint(path, tree, config=CONFIG)


def test_a_save_cut_short_is_never_a_checkpoint(tmp_path, monkeypatch):
    store = CheckpointStore(tmp_path, keep=3)
    store.save(0, _tree(), config=CONFIG)

    # A save that dies after orbax wrote the items and before it renamed its
    # temporary directory (as SIGKILL there would leave it).
    class Killed(BaseException):
        pass

    def killed(self, directory):
        raise Killed

    monkeypatch.setattr(ocp.CompositeCheckpointHandler, "finalize", killed)
    with pytest.raises(Killed):
        store.save(1, _tree(), config=CONFIG)
    monkeypatch.undo()

    unfinished = [p for p in tmp_path.iterdir() if p.name != "chunk_000000"]
    assert [p.name.split(".")[0] for p in unfinished] == ["chunk_000001"]
    items = sorted(p.name.split(".")[0] for p in unfinished[0].iterdir())
    assert ckpt_module.STATE in items and ckpt_module.MANIFEST in items
    assert store.chunks() == [0]
    with pytest.raises(CheckpointError, match="checkpoint"):
        restore_checkpoint(unfinished[0], _tree(), config=CONFIG)
    # A rerun opens the store again: orbax removes what the killed save left
    # (before its first save returns).
    with CheckpointStore(tmp_path, keep=3) as again:
        again.save(1, _tree(), config=CONFIG)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "chunk_000000",
        "chunk_000001",
    ]


def test_store_keeps_the_newest(tmp_path):
    store = CheckpointStore(tmp_path, keep=2)
    for chunk in range(5):
        store.save(chunk, {"c": jnp.asarray(chunk)}, config=CONFIG)
    assert store.chunks() == [3, 4]
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "chunk_000003",
        "chunk_000004",
    ]
    with pytest.raises(CheckpointError, match="already exists"):
        store.save(4, {"c": jnp.asarray(4)}, config=CONFIG)
    assert int(store.restore(4, {"c": jnp.asarray(0)}, config=CONFIG)["c"]) == 4


def test_store_refuses_a_renamed_checkpoint(tmp_path):
    store = CheckpointStore(tmp_path, keep=2)
    store.save(1, {"c": jnp.asarray(1)}, config=CONFIG)
    (tmp_path / "chunk_000001").rename(tmp_path / "chunk_000007")
    with pytest.raises(CheckpointError, match="manifest is for chunk 1"):
        store.restore(7, {"c": jnp.asarray(0)}, config=CONFIG)


def test_store_validates_keep(tmp_path):
    with pytest.raises(ValueError, match="keep"):
        CheckpointStore(tmp_path, keep=0)


def test_a_checkpoint_of_the_older_format_is_named_as_such(tmp_path):
    old = tmp_path / "chunk_000003"
    (old / "state").mkdir(parents=True)
    (old / "manifest.json").write_text('{"format": "acerjax-checkpoint-v1"}')
    with pytest.raises(CheckpointError, match="older acerjax format"):
        restore_checkpoint(old, {"x": jnp.ones(1)}, config=CONFIG)
