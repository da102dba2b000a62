"""Pytrees shared by the learner's components.

Shapes use ``T`` for the episode length (control steps), ``E`` for a number of episodes and
``B`` for a batch of transitions. Every field is a ``jax.Array``: these trees can be jitted,
vmapped, donated and checkpointed as they are.
"""

from __future__ import annotations

from typing import NamedTuple

import jax

__all__ = ["Batch", "Episode"]


class Episode(NamedTuple):
    """Whole episodes, as collected by a rollout and stored by the replay buffer.

    An episode of ``T`` transitions holds ``T + 1`` observations and achieved goals (the
    reset state and every state after a step) and ``T`` actions, as in the reference
    (baselines ``her`` at b71152e). The desired goal is constant within an episode in every
    gymnasium-robotics task, so it is stored once per episode.
    """

    obs: jax.Array  # (E, T + 1, obs_size) float32, obs["observation"]
    achieved_goal: jax.Array  # (E, T + 1, goal_size) float32
    desired_goal: jax.Array  # (E, goal_size) float32, the goal given at reset
    action: jax.Array  # (E, T, action_size) float32, the action applied at each step
    success: jax.Array  # (E,) float32, info["is_success"] after the last step


class Batch(NamedTuple):
    """A batch of (possibly relabelled) transitions, as a sampler hands it to the learner.

    ``reward`` is recomputed with the env's ``compute_reward(next_achieved_goal,
    desired_goal)`` for the (relabelled) goal. The index fields say where each transition
    came from, so that prioritised samplers can update their scores from the TD errors.
    """

    obs: jax.Array  # (B, obs_size) float32, o_t
    achieved_goal: jax.Array  # (B, goal_size) float32, ag_t
    desired_goal: jax.Array  # (B, goal_size) float32, the (relabelled) goal g
    action: jax.Array  # (B, action_size) float32, u_t
    reward: jax.Array  # (B,) float32, compute_reward(ag_{t+1}, g)
    next_obs: jax.Array  # (B, obs_size) float32, o_{t+1}
    next_achieved_goal: jax.Array  # (B, goal_size) float32, ag_{t+1}
    weight: jax.Array  # (B,) float32, importance weight of each transition (1 when uniform)
    episode_idx: jax.Array  # (B,) int32, buffer slot of the transition's episode
    t_idx: jax.Array  # (B,) int32, time step t in [0, T - 1]
    goal_episode_idx: jax.Array  # (B,) int32, buffer slot the goal came from
    goal_t_idx: jax.Array  # (B,) int32, index in [0, T] of the achieved goal used as goal
    relabelled: jax.Array  # (B,) bool, whether g is a hindsight goal
