"""Checkpoints of the whole training state with orbax.

A checkpoint holds every array of the ``TrainState`` (parameters, target networks,
optimiser states, normaliser, replay buffer, sampler state, counters). PRNG keys are not
state: the CLI derives epoch ``e``'s key as ``fold_in(PRNGKey(seed), e)``, so the seed in the
run's ``config.json`` and the epoch counter in the checkpoint make a resumed run identical to
an uninterrupted one.

Orbax writes each step to a temporary directory and renames it only once every file is on
disk, so a crash never leaves a half-written checkpoint that :func:`restore` would read.
"""

from __future__ import annotations

import os
from typing import Any, TypeVar

__all__ = ["CheckpointStore"]

T = TypeVar("T")


class CheckpointStore:
    """Saves and restores training states under ``directory/<step>``.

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
        self._manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True),
        )

    def save(self, step: int, state: Any) -> None:
        """Writes ``state`` as checkpoint ``step`` and waits until it is committed."""
        self._manager.save(int(step), args=self._ocp.args.StandardSave(state), force=True)
        self._manager.wait_until_finished()

    def latest_step(self) -> int | None:
        """The newest committed step, or None when there is none."""
        return self._manager.latest_step()

    def restore(self, template: T, step: int | None = None) -> T:
        """Reads checkpoint ``step`` (default: the newest) into the structure of ``template``.

        Raises:
          FileNotFoundError: when the directory holds no committed checkpoint.
        """
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        restored = self._manager.restore(int(step), args=self._ocp.args.StandardRestore(template))
        import jax

        # orbax returns containers of the template's kind for dicts/lists; rebuild the exact
        # pytree type (NamedTuples, flax dataclasses) from the template's treedef.
        leaves = jax.tree_util.tree_leaves(restored)
        return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(template), leaves)

    def close(self) -> None:
        self._manager.close()
