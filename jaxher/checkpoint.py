"""Checkpoints of the whole training state with orbax, each verified against its digest.

A checkpoint holds every array of the ``TrainState`` (parameters, target networks,
optimiser states, normaliser, replay buffer, sampler state, counters). PRNG keys are not
state: a seed's epoch ``e`` uses ``fold_in(k_run, e)`` (:func:`jaxher.runner.seed_keys`),
so the seeds in the run's ``config.json`` and the epoch counter in the checkpoint make a
resumed run identical to an uninterrupted one.

Integrity. Before orbax writes step ``s``, :meth:`CheckpointStore.save` writes
``<directory>/<s>.digest.json``: a 64-bit position-dependent checksum of every array,
computed on the device in one pass. Orbax writes the step to a temporary directory and
renames it once every file is on disk, so a crash never leaves a half-written checkpoint.
:meth:`CheckpointStore.restore_newest` restores the newest step whose arrays match their
digest; a step that does not restore, has no digest or does not match is named in one line
and skipped for the next older one, and with ``quarantine=True`` (a resume, which will write
new steps) renamed to ``<s>.damaged``, kept but out of orbax's sight. No intact step at all
is a :class:`CheckpointError`, with nothing changed.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["CheckpointError", "CheckpointStore", "state_digest"]

T = TypeVar("T")
DIGEST_SUFFIX = ".digest.json"


class CheckpointError(ValueError):
    """A checkpoint directory with steps but none that restores and matches its digest."""


def _leaf_sums(x):
    """Two uint32 sums of ``x``'s 32-bit words, weighted by position (mod 2**32)."""
    import jax
    import jax.numpy as jnp

    if x.dtype.itemsize == 4:
        u = jax.lax.bitcast_convert_type(x, jnp.uint32).reshape(-1)
    else:  # bool, uint8, float16, ...: widen (no 8-byte dtypes without x64)
        u = x.astype(jnp.uint32).reshape(-1)
    i = jnp.arange(u.shape[0], dtype=jnp.uint32)
    a = jnp.sum(u * (2 * i + 1), dtype=jnp.uint32)
    b = jnp.sum((u ^ (i * jnp.uint32(0x9E3779B9))) * jnp.uint32(0x85EBCA6B), dtype=jnp.uint32)
    return jnp.stack([a, b])


def state_digest(state: Any) -> dict[str, str]:
    """``{leaf path: 16 hex digits}`` of every array of ``state``: a checksum that any
    changed, zeroed, truncated or moved word changes (not a cryptographic hash)."""
    import jax
    import numpy as np

    flat, _ = jax.tree_util.tree_flatten_with_path(state)
    paths = [jax.tree_util.keystr(p) for p, _ in flat]
    sums = jax.device_get(jax.jit(lambda xs: [_leaf_sums(x) for x in xs])([x for _, x in flat]))
    return {
        p: "".join(f"{int(v):08x}" for v in np.asarray(s)) for p, s in zip(paths, sums, strict=True)
    }


class CheckpointStore:
    """Saves and restores training states under ``directory/<step>``, with digests.

    Args:
      directory: checkpoint root, created on first save.
      max_to_keep: how many of the newest checkpoints to keep.
    """

    def __init__(self, directory: str | os.PathLike, max_to_keep: int = 2):
        if max_to_keep < 1:
            raise ValueError(f"max_to_keep must be >= 1, got {max_to_keep}")
        import orbax.checkpoint as ocp  # deferred: importing orbax starts nothing, but is slow

        self._ocp = ocp
        self.directory = os.path.abspath(os.fspath(directory))
        self.skipped: list[int] = []  # the steps the last restore_newest skipped, newest first
        self._manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True),
        )

    def _digest_path(self, step: int) -> str:
        return os.path.join(self.directory, f"{int(step)}{DIGEST_SUFFIX}")

    def save(self, step: int, state: Any) -> None:
        """Writes ``state`` as checkpoint ``step`` (its digest first) and waits until both are
        committed."""
        import jax

        digest = state_digest(state)
        if jax.process_index() == 0:
            os.makedirs(self.directory, exist_ok=True)
            tmp = self._digest_path(step) + ".tmp"
            with open(tmp, "w") as f:
                json.dump(digest, f)
            os.replace(tmp, self._digest_path(step))
        self._manager.save(int(step), args=self._ocp.args.StandardSave(state), force=True)
        self._manager.wait_until_finished()
        if jax.process_index() == 0:
            self._prune_digests()

    def _prune_digests(self) -> None:
        keep = {int(s) for s in self._manager.all_steps()}
        for name in os.listdir(self.directory):
            if name.endswith(DIGEST_SUFFIX) and name[: -len(DIGEST_SUFFIX)].isdigit():
                if int(name[: -len(DIGEST_SUFFIX)]) not in keep:
                    os.remove(os.path.join(self.directory, name))

    def steps(self) -> list[int]:
        """The committed steps, oldest first."""
        return sorted(int(s) for s in self._manager.all_steps())

    def latest_step(self) -> int | None:
        """The newest committed step, or None when there is none."""
        return self._manager.latest_step()

    def _restore_step(self, template: T, step: int) -> T:
        restored = self._manager.restore(int(step), args=self._ocp.args.StandardRestore(template))
        import jax

        # orbax returns containers of the template's kind for dicts/lists; rebuild the exact
        # pytree type (NamedTuples, flax dataclasses) from the template's treedef.
        leaves = jax.tree_util.tree_leaves(restored)
        return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(template), leaves)

    def _check(self, step: int, state: Any) -> str | None:
        """Why ``state`` (restored from ``step``) is not intact, or None."""
        path = self._digest_path(step)
        if not os.path.isfile(path):
            return "no digest to verify it against"
        try:
            with open(path) as f:
                stored = json.load(f)
        except (OSError, json.JSONDecodeError) as err:
            return f"its digest file is unreadable ({err})"
        got = state_digest(state)
        bad = [k for k in got if stored.get(k) != got[k]]
        if bad or set(stored) != set(got):
            what = ", ".join(bad[:3]) + (f" and {len(bad) - 3} more" if len(bad) > 3 else "")
            return f"its arrays do not match their digest ({what or 'other arrays'})"
        return None

    def restore(self, template: T, step: int | None = None) -> T:
        """Reads checkpoint ``step`` (default: the newest intact one) into the structure of
        ``template``, verified against its digest.

        Raises:
          FileNotFoundError: when the directory holds no committed checkpoint.
          CheckpointError: when no (or not the given) checkpoint is intact.
        """
        if step is None:
            return self.restore_newest(template)[1]
        state = self._restore_step(template, step)
        why = self._check(step, state)
        if why:
            raise CheckpointError(f"checkpoint {step} in {self.directory} is damaged: {why}")
        return state

    def restore_newest(
        self,
        template: T,
        on_skip: Callable[[str], None] | None = None,
        quarantine: bool = False,
    ) -> tuple[int, T]:
        """``(step, state)`` of the newest checkpoint that restores and matches its digest.

        Args:
          template: the abstract state (shapes, dtypes, shardings) to restore into.
          on_skip: told, in one line each, of every newer checkpoint skipped and why.
          quarantine: rename skipped checkpoints to ``<step>.damaged`` (kept, out of orbax's
            sight), for a run that goes on to write new steps.

        Raises:
          FileNotFoundError: when the directory holds no committed checkpoint.
          CheckpointError: when none is intact (nothing is renamed then).
        """
        steps = self.steps()
        if not steps:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        skipped = []
        for step in reversed(steps):
            try:
                state = self._restore_step(template, step)
                why = self._check(step, state)
            except Exception as err:  # a truncated or damaged file: orbax's own error
                first = str(err).strip().splitlines()[0] if str(err).strip() else ""
                why = f"it does not restore ({type(err).__name__}: {first[:160]})"
            if why is None:
                self.skipped = [bad for bad, _ in skipped]
                for bad, reason in skipped:
                    if on_skip:
                        on_skip(
                            f"jaxher: checkpoint of epoch {bad} in {self.directory} is damaged "
                            f"({reason}); using epoch {step}"
                        )
                    if quarantine:
                        self.quarantine(bad)
                return step, state
            skipped.append((step, why))
        listing = "; ".join(f"epoch {s}: {w}" for s, w in skipped)
        raise CheckpointError(
            f"no intact checkpoint in {self.directory} ({listing}; or the run's config.json no "
            "longer matches its checkpoints); nothing was changed"
        )

    def quarantine(self, step: int) -> None:
        """Renames checkpoint ``step`` to ``<step>.damaged`` (kept, out of orbax's sight), so
        that a run going on from an older step can write that step number again."""
        import jax

        if jax.process_index() != 0:
            return
        base = os.path.join(self.directory, str(step))
        target = base + ".damaged"
        n = 1
        while os.path.exists(target):
            n += 1
            target = f"{base}.damaged-{n}"
        os.rename(base, target)
        if os.path.isfile(self._digest_path(step)):
            os.rename(self._digest_path(step), target + DIGEST_SUFFIX)
        self._manager.reload()

    def close(self) -> None:
        self._manager.close()
