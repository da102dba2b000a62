"""The interface every replay sampler implements.

A sampler decides *which* stored transitions, and which (hindsight) goals, the learner
trains on. It is a NamedTuple of pure functions over its own state pytree, so that the
learner never changes when a new sampler is added:

- ``init(spec) -> SamplerState``: allocate per-episode (or per-transition) scores for a
  buffer of ``spec.capacity_episodes`` episodes of ``spec.episode_length`` steps.
- ``on_add(sampler_state, buffer_state, slots, episodes) -> SamplerState``: called right
  after :func:`jaxher.replay.EpisodeBuffer.add` with the slots it returned
  (``capacity_episodes`` marks an episode that was not stored: write with ``mode="drop"``)
  and the episodes themselves. Scores computed once at insertion go here: DTGSH's
  trajectory diversity, HEBP's trajectory energy, HGR/PER's "max priority" for new entries.
- ``sample(key, buffer_state, sampler_state, batch_size) -> Batch``: a batch with
  relabelled goals, recomputed rewards, importance weights (``Batch.weight``) and the
  indices the transitions and goals came from. DTGSH draws ``m`` candidates by diversity
  and keeps ``k`` of them with a k-DPP here; CHER its greedy selection.
- ``update(sampler_state, batch, td_error) -> SamplerState``: called after each gradient
  step with the batch it was given and the critic's TD errors ``y - Q`` (B,), for
  prioritised samplers (HGR, PER); schedules (annealed beta, CHER's lambda) count their
  steps in the state.
- ``sample_ahead(keys, buffer_state, sampler_state, batch_size) -> Batch`` (optional;
  ``None`` for samplers whose ``update`` reads the batch or its TD errors, PER and HGR):
  the batches of ``C = keys.shape[0]`` consecutive gradient steps in one call, stacked on
  a leading (C,) axis, each exactly what ``sample(keys[i], ...)`` returns after ``i``
  ``update`` calls. Possible where ``update`` only counts steps, so the learner can draw
  a cycle's minibatches before its gradient steps (``train.sample_ahead``): DTGSH's
  k-DPPs then run as one batched call instead of one latency-bound call per step.
- ``diagnose(key, buffer_state, sampler_state, batch_size) -> dict[str, Array]``
  (optional; default: none): scalar checks of a sampler's approximations, each a worst case
  (larger is worse), on a fresh draw like ``sample``'s. The training loop calls it once an
  epoch and reports each as the metric ``sampler_<name>``, the max over shards. DTGSH with
  ``kernel="lowrank"`` reports ``dpp_certificate`` there (``<= 1``: its k-DPP draws are as
  exact as the exact kernel's).

Buffer rows ``[0, buffer_state.size)`` are the valid episodes. Per-episode scores belong
in the sampler state (indexed by buffer slot), not in the buffer, because their shape is
the sampler's business: (E,) for DTGSH/HEBP, (E, T) for PER, (E, T, T) pair priorities for
HGR.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax

from jaxher.replay import BufferSpec, BufferState
from jaxher.types import Batch, Episode

__all__ = ["Sampler", "SamplerState", "no_diagnostics"]

SamplerState = Any  # a pytree of arrays (no PRNG keys, no Python objects)


def no_diagnostics(
    key: jax.Array, buffer: BufferState, state: SamplerState, batch_size: int
) -> dict[str, jax.Array]:
    """The default ``Sampler.diagnose``: a sampler with nothing approximate to check."""
    del key, buffer, state, batch_size
    return {}


class Sampler(NamedTuple):
    """Pure functions of a replay sampler (see the module docstring for the contract)."""

    init: Callable[[BufferSpec], SamplerState]
    on_add: Callable[[SamplerState, BufferState, jax.Array, Episode], SamplerState]
    sample: Callable[[jax.Array, BufferState, SamplerState, int], Batch]
    update: Callable[[SamplerState, Batch, jax.Array], SamplerState]
    diagnose: Callable[[jax.Array, BufferState, SamplerState, int], dict[str, jax.Array]] = (
        no_diagnostics
    )
    sample_ahead: Callable[[jax.Array, BufferState, SamplerState, int], Batch] | None = None
