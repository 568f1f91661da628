"""MuJoCo's C engine as a JAX function: ``mj_step`` behind ``jax.pure_callback``.

Without an accelerator MJX is the slow way to run MuJoCo: XLA:CPU runs the
constraint solver's fixed-size, branch-free arrays, while the C engine
(``mujoco.mj_step``, float64) takes tens of microseconds per step of the
half-cheetah. :class:`CEngine` runs it from inside ``jit``/``vmap``/``scan``:
the host callback receives the whole batch at once (``vmap_method=
"broadcast_all"``) and steps it on a thread of its own (calls from XLA's
threads wait for it, one at a time): in a loop over one ``mujoco.MjData``, or
with ``threads > 1`` on MuJoCo's own thread pool (``mujoco.batch.Batch``,
kept from call to call), which gives the loop's results bit for bit.

The state that crosses the callback is what ``mj_step`` reads: ``qpos``,
``qvel`` and ``qacc_warmstart`` (the constraint solver's warm start, so that a
step depends on the previous one exactly as in MJX and in C), plus the
control. It is stored as float32 between control steps (MJX's precision);
inside a control step the C engine works in float64.

The callback is not differentiable and runs on the host: on a GPU every step
copies the batch to the host and back (``experiments/bench_cheetah_solver.py``
measures what that costs against MJX).
"""

from __future__ import annotations

import concurrent.futures

import jax
import jax.numpy as jnp
import numpy as np

try:
    import mujoco
    import mujoco.batch
except ImportError as err:
    raise ImportError(
        "the half-cheetah's C engine (acerjax.envs.cheetah_c) needs the optional"
        " mjx extra: pip install 'acerjax[mjx]'"
    ) from err

# MuJoCo's checks for a blown-up state (mj_checkPos/Vel/Acc).
_BLOWUP_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)
# The same, as indices into mujoco.batch.Batch.warning [nsim, mjNWARNING, 2],
# whose last axis is mjWarningStat's (lastinfo, number).
_BLOWUP_IDS = np.array([int(w) for w in _BLOWUP_WARNINGS])
_NUMBER = 1


class CEngine:
    """``frame_skip`` MuJoCo steps of a batch of states, from JAX.

    Args:
      model: the compiled model (its ``opt`` fields are the solver settings).
      frame_skip: MuJoCo steps per call (``>= 1``).
      threads: threads that step a batch, the engine's own included. 1 steps
        the states one after the other; more spread the states of a batch
        over a ``mujoco.batch.Batch`` thread pool, made at the first call and
        kept (grown when a larger batch comes). The results are the same bit
        for bit: each state runs the same MuJoCo computation either way.

    Example:
      >>> from acerjax.envs.cheetah_model import load_model
      >>> engine = CEngine(load_model(), frame_skip=2)
      >>> z = jnp.zeros(9)
      >>> qpos, qvel, warm, x = jax.jit(engine.step)(z, z, z, jnp.ones(6))
      >>> qpos.shape, qpos.dtype, x.shape, bool(qvel[3] != 0)
      ((9,), dtype('float32'), (), True)
    """

    def __init__(self, model: mujoco.MjModel, frame_skip: int, threads: int = 1):
        if not isinstance(threads, int) or isinstance(threads, bool) or threads < 1:
            raise ValueError(f"threads must be a positive int, got {threads!r}")
        self._model = model
        self._frame_skip = frame_skip
        self._threads = threads
        # The thread pool and its state rows, made at the first threaded call:
        # starting threads on every call would cost more than the physics.
        self._batch: mujoco.batch.Batch | None = None
        # mj_step overflows the small stacks of XLA's worker threads (it
        # segfaulted there when MJX ran in the same program), so the steps
        # run on one thread of ours, which also owns the MjData and the batch
        # (a mujoco.batch.Batch must not be called from two threads at once).
        self._worker = concurrent.futures.ThreadPoolExecutor(
            1, thread_name_prefix="mujoco-c"
        )
        self._data = mujoco.MjData(model)

    def host_step(self, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
        """What :meth:`step`'s callback runs, NumPy in and out, on our thread.

        ``host_step(qpos, qvel, qacc_warmstart, ctrl)`` with ``[..., n]``
        arrays gives float32 ``(qpos, qvel, qacc_warmstart, x)``; timing it
        apart from :meth:`step` separates the physics from the callback's
        transfers.
        """
        return self._worker.submit(self._host_step, *arrays).result()

    @property
    def threads(self) -> int:
        """Threads that step a batch (1: one state after the other)."""
        return self._threads

    def _host_step(self, qpos, qvel, warm, ctrl):
        """NumPy ``[..., n]`` batches in, float32 ``[..., n]`` batches out."""
        batch = qpos.shape[:-1]
        flat = (
            np.asarray(a, np.float64).reshape(-1, a.shape[-1])
            for a in (qpos, qvel, warm, ctrl)
        )
        step = self._step_loop if self._threads == 1 else self._step_threaded
        *outs, out_x = step(*flat)
        outs = tuple(a.reshape(*batch, -1).astype(np.float32) for a in outs)
        return (*outs, out_x.reshape(batch).astype(np.float32))

    def _step_loop(self, qpos, qvel, warm, ctrl):
        """``[B, n]`` float64 in, ``(qpos, qvel, warm [B, n], x [B])`` out."""
        out_qpos, out_qvel, out_warm = (np.empty_like(a) for a in (qpos, qvel, warm))
        out_x = np.empty(len(qpos))
        model, data = self._model, self._data
        for i in range(len(qpos)):
            # mj_step reads only these (plus zero applied forces and a time
            # that does not enter the dynamics), so reusing one MjData for
            # every state of the batch is exact.
            data.qpos[:] = qpos[i]
            data.qvel[:] = qvel[i]
            data.qacc_warmstart[:] = warm[i]
            data.ctrl[:] = ctrl[i]
            for w in _BLOWUP_WARNINGS:
                data.warning[w].number = 0
            mujoco.mj_step(model, data, nstep=self._frame_skip)
            if any(data.warning[w].number for w in _BLOWUP_WARNINGS):
                # MuJoCo resets a state that blew up to qpos0 and carries on;
                # MJX carries the NaNs/huge values on. Hand back NaN, as MJX
                # would, so the environment's "diverged" flag sees it.
                data.qpos[:] = data.qvel[:] = data.qacc_warmstart[:] = np.nan
                data.xpos[1, 0] = np.nan
            out_qpos[i], out_qvel[i] = data.qpos, data.qvel
            out_warm[i] = data.qacc_warmstart
            # xpos comes from the last step's forward pass, which precedes its
            # integration: the torso's x one MuJoCo step before the end, as in
            # MJX's data after mjx.step (the reward's reference point).
            out_x[i] = data.xpos[1, 0]
        return out_qpos, out_qvel, out_warm, out_x

    def _step_threaded(self, qpos, qvel, warm, ctrl):
        """:meth:`_step_loop` on the thread pool: the same numbers."""
        n = len(qpos)
        if self._batch is None or self._batch.nsim < n:
            self._batch = mujoco.batch.Batch(self._model, nsim=n, nthread=self._threads)
            # Bound before the first step: a derived field (xpos) is copied
            # out only by the calls after it is bound.
            self._rows = {
                k: self._batch.bind(k)
                for k in ("qpos", "qvel", "qacc_warmstart", "ctrl", "xpos")
            }
        sims, rows = self._batch, self._rows
        # The first n simulations (all of them, or ids 0..n-1 of a batch grown
        # for a larger call); the others keep whatever they held.
        ids = None if n == sims.nsim else np.arange(n, dtype=np.int32)
        rows["qpos"][:n], rows["qvel"][:n] = qpos, qvel
        rows["qacc_warmstart"][:n], rows["ctrl"][:n] = warm, ctrl
        # Counters of this call only, as the loop's; the batch keeps them per
        # simulation across calls.
        sims.warning[:n, _BLOWUP_IDS, _NUMBER] = 0
        sims.step(ids, nstep=self._frame_skip)
        blown = sims.warning[:n, _BLOWUP_IDS, _NUMBER].any(axis=-1)
        out = [rows[k][:n].copy() for k in ("qpos", "qvel", "qacc_warmstart")]
        # xpos is refreshed after each call, one substep behind the state: the
        # last forward pass, as in the loop.
        out.append(rows["xpos"][:n, 1, 0].copy())
        for a in out:
            a[blown] = np.nan  # MuJoCo reset them; hand back NaN, as the loop
        return tuple(out)

    def step(
        self,
        qpos: jax.Array,
        qvel: jax.Array,
        qacc_warmstart: jax.Array,
        ctrl: jax.Array,
    ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        """Advance ``frame_skip`` MuJoCo steps with a constant control.

        Args:
          qpos: ``[nq]`` positions.
          qvel: ``[nv]`` velocities.
          qacc_warmstart: ``[nv]`` the solver's warm start (the last step's
            ``qacc``; zeros after a reset).
          ctrl: ``[nu]`` controls (MuJoCo clamps them to ``ctrlrange``).

        Returns:
          ``(qpos [nq], qvel [nv], qacc_warmstart [nv], x ())`` float32: the
          new state and the torso's x position at the last forward pass.
        """
        f32 = jnp.float32
        result = (
            jax.ShapeDtypeStruct(jnp.shape(qpos), f32),
            jax.ShapeDtypeStruct(jnp.shape(qvel), f32),
            jax.ShapeDtypeStruct(jnp.shape(qacc_warmstart), f32),
            jax.ShapeDtypeStruct((), f32),
        )
        return jax.pure_callback(
            self.host_step,
            result,
            *(jnp.asarray(a, f32) for a in (qpos, qvel, qacc_warmstart, ctrl)),
            vmap_method="broadcast_all",
        )
