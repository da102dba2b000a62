"""DDPG + HER training loop, jittable end to end (Andrychowicz et al., 2017, Alg. 1).

    trainer = make_train(Config())
    state = jax.jit(trainer.init)(jax.random.key(0))
    run_epoch = jax.jit(trainer.run_epoch, donate_argnums=0)
    for epoch in range(n):
        state, metrics = run_epoch(state, jax.random.fold_in(run_key, epoch))

One epoch is ``cycles_per_epoch`` cycles of

1. one episode in each of ``num_envs`` envs with the exploration policy (``lax.scan``);
2. storing the valid episodes in the replay buffer and telling the sampler;
3. updating the normaliser from a HER-relabelled sample of the new episodes;
4. ``grad_steps_per_cycle`` DDPG gradient steps on sampler batches;
5. one Polyak update of the target networks;

then ``n_test_episodes`` deterministic test episodes, all inside one function. The
functions returned by :func:`make_train` are pure and not jitted: jit them (donating the
state) or vmap them over seeds, e.g. ``jax.jit(jax.vmap(trainer.train))(keys)``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxher import acting, her, samplers
from jaxher.config import Config, Derived, derive
from jaxher.ddpg import DDPG, LearnerState, make_ddpg
from jaxher.networks import make_networks
from jaxher.normalizer import InputNormalizer, InputStats, make_input_normalizer
from jaxher.replay import BufferState, EpisodeBuffer, make_episode_buffer
from jaxher.types import Episode

__all__ = ["METRICS", "TrainState", "Trainer", "make_train"]

METRICS = (
    "epoch",
    "test_success_rate",
    "train_success_rate",
    "critic_loss",
    "actor_loss",
    "q_mean",
    "env_steps",
    "episodes",
    "grad_steps",
    "buffer_size",
    "nonfinite_resets",
    "test_nonfinite_resets",
    "nonfinite_loss",
)
"""Keys of the metrics dict of ``run_epoch`` (``evaluate`` returns the ``test_*`` ones).

``env_steps`` is float32 (``episodes * T``, exact below 2**24); ``episodes``, the number of
training episodes collected (dropped ones included), is the exact int32 count.
``nonfinite_resets`` counts the epoch's training episodes dropped for a non-finite state;
``nonfinite_loss`` is True if any loss of the epoch was NaN or inf (stop the run then).
"""


class TrainState(NamedTuple):
    """Everything a run carries from epoch to epoch: arrays only (checkpointable)."""

    learner: LearnerState  # actor / critic params, targets, Adam states
    stats: InputStats  # observation and goal normaliser statistics
    buffer: BufferState  # replay buffer of whole episodes
    sampler: samplers.SamplerState  # the sampler's scores / counters
    epoch: jax.Array  # () int32, epochs completed
    episodes: jax.Array  # () int32, training episodes collected (env steps = episodes * T)
    grad_steps: jax.Array  # () int32, gradient steps taken


class Trainer(NamedTuple):
    """Pure functions of a training run (see :func:`make_train`)."""

    init: Callable[[jax.Array], TrainState]
    run_epoch: Callable[[TrainState, jax.Array], tuple[TrainState, dict[str, jax.Array]]]
    evaluate: Callable[[TrainState, jax.Array], dict[str, jax.Array]]
    train: Callable[[jax.Array], tuple[TrainState, dict[str, jax.Array]]]
    policy: Callable[[TrainState, jax.Array, jax.Array], jax.Array]  # (state, obs, goal) -> u
    config: Config
    derived: Derived
    env: Any


class _Parts(NamedTuple):
    """The components a run is composed of (Python objects, closed over)."""

    cfg: Config
    derived: Derived
    env: Any
    normalizer: InputNormalizer
    ddpg: DDPG
    buffer: EpisodeBuffer
    sampler: samplers.Sampler


class _CycleMetrics(NamedTuple):
    successes: jax.Array  # () float32, successful valid training episodes
    valid: jax.Array  # () int32, valid training episodes
    critic_loss: jax.Array  # () float32, mean over the cycle's gradient steps
    actor_loss: jax.Array  # () float32
    q_mean: jax.Array  # () float32
    nonfinite_loss: jax.Array  # () bool


def _build(cfg: Config, env: Any) -> _Parts:
    """Validates ``cfg`` against ``env`` and builds every component (nothing is traced)."""
    for name in ("reset", "step", "compute_reward"):
        if not callable(getattr(env, name, None)):
            raise ValueError(f"env {env!r} has no method {name!r}; expected an envs.GoalEnv")
    d = derive(cfg, env)
    normalizer = make_input_normalizer(
        d.obs_size,
        d.goal_size,
        eps=cfg.ddpg.norm_eps,
        clip_range=cfg.ddpg.norm_clip,
        clip_raw=cfg.ddpg.clip_obs,
    )
    networks = make_networks(
        d.obs_size,
        d.goal_size,
        d.action_size,
        hidden_sizes=cfg.ddpg.hidden_sizes,
        max_u=cfg.ddpg.max_u,
    )
    buffer = make_episode_buffer(
        capacity=cfg.replay.capacity,
        episode_length=d.episode_length,
        obs_size=d.obs_size,
        goal_size=d.goal_size,
        action_size=d.action_size,
        replacement=cfg.replay.replacement,
    )
    sampler = samplers.make(
        cfg.train.sampler,
        compute_reward=env.compute_reward,
        strategy=cfg.replay.strategy,
        replay_k=cfg.replay.replay_k,
        # the reference's per-task settings (e.g. DTGSH's sigma), under the user's options
        **{
            **samplers.task_options(cfg.train.sampler, cfg.train.env),
            **dict(cfg.train.sampler_options),
        },
    )
    ddpg = make_ddpg(networks, normalizer, cfg.ddpg, gamma=d.gamma, clip_return=d.clip_return)
    return _Parts(cfg, d, env, normalizer, ddpg, buffer, sampler)


def _init(p: _Parts, key: jax.Array) -> TrainState:
    zero = jnp.zeros((), jnp.int32)
    return TrainState(
        learner=p.ddpg.init(key),
        stats=p.normalizer.init(),
        buffer=p.buffer.init(),
        sampler=p.sampler.init(p.buffer.spec),
        epoch=zero,
        episodes=zero,
        grad_steps=zero,
    )


def _policy(p: _Parts, state: TrainState, obs: jax.Array, goal: jax.Array) -> jax.Array:
    return p.ddpg.policy(state.learner.actor, state.stats, obs, goal)


def _explore(p: _Parts, state: TrainState, key: jax.Array, obs: jax.Array, goal: jax.Array):
    c = p.cfg.ddpg
    return acting.exploration_action(
        key,
        _policy(p, state, obs, goal),
        noise_eps=c.noise_eps,
        random_eps=c.random_eps,
        max_u=c.max_u,
    )


def _update_stats(
    p: _Parts, stats: InputStats, episodes: Episode, valid: jax.Array, key: jax.Array
) -> InputStats:
    """Updates the normaliser from ``N * T`` HER transitions of the new episodes.

    As the reference's ``_update_normalizer``, so the goal statistics include relabelled
    goals; transitions of (or with goals from) dropped episodes get weight 0.
    """
    n = valid.shape[0]
    batch = her.sample_transitions(
        key,
        episodes,
        n,
        n * p.derived.episode_length,
        p.cfg.replay.strategy,
        p.derived.relabel_p,
        p.env.compute_reward,
    )
    weight = valid[batch.episode_idx] & valid[batch.goal_episode_idx]
    return p.normalizer.update(stats, batch.obs, batch.desired_goal, weight)


def _grad_steps(p: _Parts, state: TrainState, key: jax.Array):
    """``grad_steps_per_cycle`` sampler batches and DDPG updates (``lax.scan``)."""

    def step(carry, k):
        learner, sampler_state = carry
        batch = p.sampler.sample(k, state.buffer, sampler_state, p.cfg.train.batch_size)
        learner, info = p.ddpg.update(learner, state.stats, batch)
        sampler_state = p.sampler.update(sampler_state, batch, info.td_error)
        return (learner, sampler_state), (info.critic_loss, info.actor_loss, info.q_mean)

    keys = jax.random.split(key, p.cfg.train.grad_steps_per_cycle)
    (learner, sampler_state), losses = jax.lax.scan(step, (state.learner, state.sampler), keys)
    return learner, sampler_state, losses


def _cycle(p: _Parts, state: TrainState, key: jax.Array) -> tuple[TrainState, _CycleMetrics]:
    """Collect, store, update the normaliser, train, update the targets."""
    k_roll, k_add, k_norm, k_train = jax.random.split(key, 4)
    t = p.cfg.train
    act = functools.partial(_explore, p, state)
    episodes, info = acting.rollout(
        p.env, act, k_roll, t.num_envs, p.derived.episode_length, p.derived.batching
    )
    buffer, slots = p.buffer.add(state.buffer, episodes, k_add, info.valid)
    state = state._replace(
        buffer=buffer,
        sampler=p.sampler.on_add(state.sampler, buffer, slots, episodes),
        stats=_update_stats(p, state.stats, episodes, info.valid, k_norm),
    )
    learner, sampler_state, (c_loss, a_loss, q) = _grad_steps(p, state, k_train)
    state = state._replace(
        learner=p.ddpg.update_targets(learner),
        sampler=sampler_state,
        episodes=state.episodes + t.num_envs,
        grad_steps=state.grad_steps + t.grad_steps_per_cycle,
    )
    metrics = _CycleMetrics(
        successes=info.success.sum(),
        valid=info.valid.sum(dtype=jnp.int32),
        critic_loss=c_loss.mean(),
        actor_loss=a_loss.mean(),
        q_mean=q.mean(),
        nonfinite_loss=~(jnp.isfinite(c_loss).all() & jnp.isfinite(a_loss).all()),
    )
    return state, metrics


def _evaluate(p: _Parts, state: TrainState, key: jax.Array) -> dict[str, jax.Array]:
    """``n_test_episodes`` deterministic episodes, one per env, in parallel."""
    n = p.cfg.train.n_test_episodes
    act = lambda k, obs, goal: _policy(p, state, obs, goal)
    _, info = acting.rollout(p.env, act, key, n, p.derived.episode_length, p.derived.batching)
    return {
        "test_success_rate": info.success.mean(),
        "test_nonfinite_resets": n - info.valid.sum(dtype=jnp.int32),
    }


def _run_epoch(p: _Parts, state: TrainState, key: jax.Array):
    k_cycles, k_test = jax.random.split(key)
    keys = jax.random.split(k_cycles, p.cfg.train.cycles_per_epoch)
    state, m = jax.lax.scan(functools.partial(_cycle, p), state, keys)
    state = state._replace(epoch=state.epoch + 1)
    n_train = p.cfg.train.cycles_per_epoch * p.cfg.train.num_envs
    valid = m.valid.sum()
    metrics = {
        "epoch": state.epoch,
        "train_success_rate": m.successes.sum() / jnp.maximum(valid, 1),
        "critic_loss": m.critic_loss.mean(),
        "actor_loss": m.actor_loss.mean(),
        "q_mean": m.q_mean.mean(),
        "env_steps": state.episodes.astype(jnp.float32) * p.derived.episode_length,
        "episodes": state.episodes,
        "grad_steps": state.grad_steps,
        "buffer_size": state.buffer.size,
        "nonfinite_resets": n_train - valid,
        "nonfinite_loss": m.nonfinite_loss.any(),
        **_evaluate(p, state, k_test),
    }
    return state, {k: metrics[k] for k in METRICS}


def _train(p: _Parts, key: jax.Array):
    k_init, k_run = jax.random.split(key)

    def epoch(state, e):
        return _run_epoch(p, state, jax.random.fold_in(k_run, e))

    return jax.lax.scan(epoch, _init(p, k_init), jnp.arange(p.cfg.train.epochs))


def make_train(cfg: Config, env: Any = None) -> Trainer:
    """Builds a DDPG + HER training run for ``cfg``.

    Everything is validated here, before anything is traced: the config, the env's sizes,
    the buffer capacity against ``num_envs``, the sampler and its options.

    Args:
      cfg: the run's :class:`jaxher.config.Config`.
      env: the :class:`envs.base.GoalEnv` to train on; default ``envs.make(cfg.train.env)``
        (an env given here takes precedence over ``cfg.train.env``).

    Returns:
      A :class:`Trainer`:

      - ``init(key) -> TrainState``: fresh networks, empty buffer and statistics;
      - ``run_epoch(state, key) -> (state, metrics)``: one whole epoch (cycles, then test
        episodes); pass ``jax.random.fold_in(run_key, epoch)`` as the key;
      - ``evaluate(state, key) -> metrics``: ``n_test_episodes`` deterministic episodes;
      - ``train(key) -> (state, metrics)``: ``init(k_init)`` then ``epochs`` epochs with keys
        ``fold_in(k_run, e)``, where ``k_init, k_run = jax.random.split(key)``; metrics
        stacked over epochs (``lax.scan``); vmappable over keys;
      - ``policy(state, obs, goal) -> action``: the deterministic policy.

    Raises:
      ValueError: for an unknown env or sampler, a sampler option, or a config that does not
        fit the env.
    """
    if not isinstance(cfg, Config):
        raise ValueError(f"cfg must be a jaxher.config.Config, got {type(cfg).__name__}")
    if env is None:
        import envs  # deferred: only needed to build the env by name

        env = envs.make(cfg.train.env)
    p = _build(cfg, env)
    return Trainer(
        init=functools.partial(_init, p),
        run_epoch=functools.partial(_run_epoch, p),
        evaluate=functools.partial(_evaluate, p),
        train=functools.partial(_train, p),
        policy=functools.partial(_policy, p),
        config=cfg,
        derived=p.derived,
        env=env,
    )
