"""Skills run in a chain: naive sequential stitching and learned transition policies.

A composite task (pick, then place) is solved by a chain of skills: primitive policies,
each trained on its own goal task with the ordinary learner, run one after the other in
the composite env. A skill ends when it succeeds or runs out of time, and the next one
takes over from wherever it ended (:func:`make_chain`). Naive sequential stitching is
exactly that. It fails where one skill's end states lie outside the states the next
skill was trained from; Lee et al. (2019), "Composing Complex Skills by Learning
Transition Policies" (ICLR), bridge the gap with a *transition policy* per skill, run
before the skill starts, trained on a dense reward from a *proximity predictor* ``P(s)``
that estimates how close ``s`` is to the states from which the next skill succeeds.

Pieces, all pure and jittable:

- :class:`Skill`, :func:`skill_from_policy`: a primitive as the chain runs it;
- :func:`make_chain`: the chain over a batch of composite envs, ``run(key, n)``;
- :func:`make_proximity`: the proximity predictor, its labels and loss (Lee et al.,
  Sec. 3.2): on the states of transitions after which the skill succeeded,
  ``(P(s_t) - delta^(T - t))^2``; on those after which it failed, ``P(s_t)^2``;
- :func:`proximity_data`: transition trajectories and their labels, from rollouts;
- :class:`TransitionEnv`: the transition into a skill as a goal env that
  :func:`jaxher.make_train` trains like any other, rewarded ``P(s_{t+1}) - P(s_t)``
  (Lee et al., Eq. 3);
- :func:`train_transition`: rounds of (collect, fit ``P``, train the transition policy).

Lee et al. train the predictor and the policy together, from one stream of experience;
here they alternate in rounds, ``P`` frozen while the policy trains, because the learner
compiles its env once. A chain's observation of the composite env is its goal dict
(``State.obs``), so skills and transitions see what a policy sees.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs._checks import is_finite_number, is_int
from envs.base import GoalEnv, State, default_batching, goal_obs, over_envs, select_envs

__all__ = [
    "CHAINS",
    "Chain",
    "ChainResult",
    "Proximity",
    "ProximityData",
    "ProximityState",
    "Skill",
    "Transition",
    "TransitionEnv",
    "jaco_pick_and_place_skills",
    "make_chain",
    "make_proximity",
    "proximity_data",
    "skill_from_policy",
    "train_transition",
    "transition_from_policy",
]

Obs = dict  # one env's goal dict: {"observation", "achieved_goal", "desired_goal"}


class Skill(NamedTuple):
    """A primitive as a chain runs it.

    Attributes:
      name: for reports.
      act: ``obs -> action`` of one env (the composite env's goal dict; pure).
      done: ``obs -> bool``: the skill has succeeded (it ends and the next one starts).
      time_limit: steps after which the skill ends unsuccessful.
    """

    name: str
    act: Callable[[Obs], jax.Array]
    done: Callable[[Obs], jax.Array]
    time_limit: int


class Transition(NamedTuple):
    """A transition policy, run before its skill starts.

    Attributes:
      act: ``obs -> action`` of one env.
      ready: ``obs -> bool``: the skill may start (e.g. the proximity passed a threshold).
      time_limit: steps after which the skill starts regardless.
    """

    act: Callable[[Obs], jax.Array]
    ready: Callable[[Obs], jax.Array]
    time_limit: int


def _check_limit(what: str, limit: Any) -> None:
    if not ((is_int(limit) or isinstance(limit, np.integer)) and limit >= 1):
        raise ValueError(f"{what} time_limit must be a positive int, got {limit!r}")


def skill_from_policy(
    name: str,
    policy: Any,
    observe: Callable[[Obs], tuple[jax.Array, jax.Array]],
    done: Callable[[Obs], jax.Array],
    time_limit: int,
) -> Skill:
    """A :class:`Skill` from a trained policy (:class:`jaxher.pretrained.Policy`).

    Args:
      name: the skill's name.
      policy: the primitive's policy (``pretrained.load``, ``pretrained.export``).
      observe: ``obs -> (observation, goal)``: what the primitive's policy sees, built from
        the composite env's goal dict (e.g. the object as the goal of a reach).
      done: ``obs -> bool``, the primitive's success in the composite env.
      time_limit: the primitive's time limit.
    """
    from jaxher import pretrained

    _check_limit(f"skill {name!r}", time_limit)

    def act(obs: Obs) -> jax.Array:
        o, g = observe(obs)
        return pretrained.act(policy, o, g)

    return Skill(name, act, done, int(time_limit))


def jaco_pick_and_place_skills(
    pick: Any, place: Any, *, lift_z: float = 0.2, time_limit: int = 50
) -> tuple[Skill, Skill]:
    """``JacoPickAndPlace`` as the chain ``(pick, place)`` of the ``JacoPick`` and
    ``JacoPlace`` policies (:mod:`envs.jaco.tasks`), the composite task of the goal-based
    Jaco tasks.

    The pick skill's goal is the ball lifted to ``lift_z`` right above where it is; it ends
    when the ball is within Pick's 0.01 m of that height. The place skill's goal is the
    composite task's; it ends on the composite task's success (0.05 m). The three tasks share
    the observation layout (39 entries), so both policies read it as it is.

    Args:
      pick, place: :class:`jaxher.pretrained.Policy` of the two tasks.
      lift_z: height (m) of the pick skill's goal, inside Pick's goal range [0.1, 0.25].
      time_limit: steps of each skill (the tasks' episode length).

    Raises:
      ValueError: a policy of other sizes, ``lift_z`` outside Pick's goal range.
    """
    for what, policy in (("pick", pick), ("place", place)):
        sizes = (policy.meta.get("obs_size"), policy.meta.get("goal_size"),
                 policy.meta.get("action_size"))  # fmt: skip
        if sizes != (39, 3, 7):
            raise ValueError(f"the {what} policy has (obs, goal, action) sizes {sizes}; the "
                             "Jaco object tasks have (39, 3, 7)")  # fmt: skip
    if not 0.1 <= lift_z <= 0.25:
        raise ValueError(f"lift_z must lie in JacoPick's goal range [0.1, 0.25], got {lift_z!r}")
    ball = lambda obs: obs["observation"][27:30]
    lifted = lambda obs: jnp.concatenate([ball(obs)[:2], jnp.full((1,), lift_z)])
    pick_skill = skill_from_policy(
        "pick", pick, lambda o: (o["observation"], lifted(o)),
        lambda o: jnp.abs(ball(o)[2] - lift_z) < 0.01, time_limit,
    )  # fmt: skip
    place_skill = skill_from_policy(
        "place", place, lambda o: (o["observation"], o["desired_goal"]),
        lambda o: jnp.linalg.norm(ball(o) - o["desired_goal"]) < 0.05, time_limit,
    )  # fmt: skip
    return pick_skill, place_skill


CHAINS: dict[str, Callable[..., tuple[Skill, ...]]] = {
    "jaco_pick_and_place": jaco_pick_and_place_skills,
}
"""Chains by name, for :mod:`jaxher.experiments`: ``CHAINS[name](*policies)`` gives the
chain's skills from one policy a skill, in order."""


class ChainState(NamedTuple):
    """A batch of composite envs under a chain; N envs, K skills."""

    env: State  # the composite envs' states, leading axis N
    skill: jax.Array  # (N,) int32, the running skill; K once the chain has ended
    phase: jax.Array  # (N,) int32, 1 while the skill's transition runs, else 0
    steps: jax.Array  # (N,) int32, steps in the current skill or transition
    succeeded: jax.Array  # (N, K) bool, which skills ended by succeeding


class ChainResult(NamedTuple):
    """What :meth:`Chain.run` returns."""

    success: jax.Array  # (N,) float32, the composite env's is_success where the chain ended
    skill_success: jax.Array  # (N, K) bool, skills that ended by succeeding
    steps: jax.Array  # (N,) int32, env steps the chain took
    final: ChainState  # the chain's state at the end
    trace: Any  # with trace=True: per step (skill, phase, obs), time axis first; else None


class Chain(NamedTuple):
    """Pure functions of a chain over N composite envs (see :func:`make_chain`)."""

    init: Callable[[State], ChainState]  # composite envs' states -> chain state
    step: Callable[[ChainState], ChainState]
    run: Callable[..., ChainResult]  # (key, n, trace=False) -> result; jit with n static
    length: int  # env steps that every skill and transition at its time limit take
    skills: tuple[Skill, ...]
    transitions: tuple[Transition | None, ...]


def make_chain(
    env: Any, skills: Sequence[Skill], transitions: Sequence[Transition | None] | None = None
) -> Chain:
    """Skills run one after the other in ``env``, each until it succeeds or times out.

    Without ``transitions`` this is naive sequential stitching. ``transitions[k]``, where
    not None, runs before skill ``k`` until it is ready or times out (Lee et al., 2019).
    Once the last skill has ended an env is no longer stepped: the chain's result is the
    composite env's ``is_success`` there.

    Args:
      env: the composite goal env (its ``reset``/``step`` over one env).
      skills: the skills, in order.
      transitions: None, or one entry per skill.

    Returns:
      A :class:`Chain`.

    Raises:
      ValueError: no skills, a transitions list of another length, a bad time limit.
    """
    skills = tuple(skills)
    if not skills or not all(isinstance(s, Skill) for s in skills):
        raise ValueError(f"skills must be a non-empty sequence of Skill, got {skills!r}")
    K = len(skills)
    transitions = (None,) * K if transitions is None else tuple(transitions)
    if len(transitions) != K:
        raise ValueError(f"transitions has {len(transitions)} entries for {K} skills")
    for s in skills:
        _check_limit(f"skill {s.name!r}", s.time_limit)
    for k, t in enumerate(transitions):
        if t is not None:
            if not isinstance(t, Transition):
                raise ValueError(f"transitions[{k}] must be a Transition or None, got {t!r}")
            _check_limit(f"transitions[{k}]", t.time_limit)
    length = sum(s.time_limit for s in skills) + sum(t.time_limit for t in transitions if t)
    limits = jnp.asarray([s.time_limit for s in skills], jnp.int32)
    t_limits = jnp.asarray([t.time_limit if t else 1 for t in transitions], jnp.int32)
    has_t = jnp.asarray([t is not None for t in transitions] + [False])  # (K + 1,)
    batching = default_batching(env)
    env_step = over_envs(env.step, batching)
    none_ready = lambda obs: jnp.ones((), bool)
    zero_act = lambda obs: jnp.zeros((env.action_size,), jnp.float32)

    def per_env(fns: Sequence[Callable], k: jax.Array, obs: Obs) -> jax.Array:
        """``fns[k](obs)`` for each env's own ``k`` (every branch runs under vmap)."""
        return jax.vmap(lambda k, o: jax.lax.switch(k, fns, o))(jnp.minimum(k, K - 1), obs)

    skill_act = [s.act for s in skills]
    skill_done = [s.done for s in skills]
    trans_act = [t.act if t else zero_act for t in transitions]
    trans_ready = [t.ready if t else none_ready for t in transitions]

    def init(env_state: State) -> ChainState:
        n = env_state.obs["desired_goal"].shape[0]
        zeros = jnp.zeros((n,), jnp.int32)
        return ChainState(env_state, zeros, jnp.broadcast_to(has_t[0], (n,)).astype(jnp.int32),
                          zeros, jnp.zeros((n, K), bool))  # fmt: skip

    def step(cs: ChainState) -> ChainState:
        running = cs.skill < K
        obs = cs.env.obs
        action = jnp.where((cs.phase == 1)[:, None], per_env(trans_act, cs.skill, obs),
                           per_env(skill_act, cs.skill, obs))  # fmt: skip
        action = jnp.where(running[:, None], action, 0.0)
        env_state = select_envs(running, env_step(cs.env, action), cs.env)
        obs = env_state.obs
        steps = cs.steps + 1
        k = jnp.minimum(cs.skill, K - 1)
        done = per_env(skill_done, cs.skill, obs).astype(bool)
        skill_ends = running & (cs.phase == 0) & (done | (steps >= limits[k]))
        ready = per_env(trans_ready, cs.skill, obs).astype(bool)
        trans_ends = running & (cs.phase == 1) & (ready | (steps >= t_limits[k]))
        hit = jax.nn.one_hot(k, K, dtype=bool) & skill_ends[:, None]
        succeeded = jnp.where(hit, done[:, None], cs.succeeded)
        skill = cs.skill + skill_ends
        phase = jnp.where(skill_ends, has_t[skill].astype(jnp.int32),
                          jnp.where(trans_ends, 0, cs.phase))  # fmt: skip
        steps = jnp.where(skill_ends | trans_ends, 0, steps)
        return ChainState(env_state, skill.astype(jnp.int32), phase, steps, succeeded)

    reset = over_envs(env.reset, batching)

    def run(key: jax.Array, n: int, trace: bool = False) -> ChainResult:
        cs = init(reset(jax.random.split(key, n)))

        def body(cs, _):
            new = step(cs)
            out = (new.skill, new.phase, new.env.obs) if trace else None
            return new, (out, (cs.skill < K).astype(jnp.int32))

        final, (tr, took) = jax.lax.scan(body, cs, None, length=length)
        success = final.env.info["is_success"].astype(jnp.float32)
        return ChainResult(success, final.succeeded, took.sum(0), final, tr)

    return Chain(init, step, run, length, skills, transitions)


# --- the proximity predictor ------------------------------------------------------------


class ProximityState(NamedTuple):
    """The predictor's parameters and optimiser state."""

    params: Any  # flax parameters of the MLP
    opt_state: Any  # optax state
    updates: jax.Array  # () int32, gradient steps taken


class Proximity(NamedTuple):
    """Pure functions of a proximity predictor (see :func:`make_proximity`)."""

    init: Callable[[jax.Array], ProximityState]
    predict: Callable[[Any, jax.Array], jax.Array]  # (params, x (..., d)) -> (...,) in (0, 1)
    labels: Callable[[jax.Array, jax.Array], jax.Array]
    loss: Callable[[Any, jax.Array, jax.Array, jax.Array, jax.Array], jax.Array]
    update: Callable[..., tuple[ProximityState, jax.Array]]
    delta: float


def make_proximity(
    input_size: int,
    *,
    hidden_sizes: Sequence[int] = (64, 64),
    learning_rate: float = 1e-3,
    delta: float = 0.95,
) -> Proximity:
    """The proximity predictor of Lee et al. (2019), Sec. 3.2: ``P(s)`` in ``(0, 1)``.

    A state ``t`` steps before the end of a transition after which the skill succeeded
    has proximity ``delta^t``; one of a transition after which it failed has 0. ``P`` is
    an MLP with a sigmoid output fitted to those labels by the loss (Lee et al., Eq. 2)

        ``L = 1/2 E_{s in success}[(P(s) - delta^t)^2] + 1/2 E_{s in failure}[P(s)^2]``,

    each expectation a mean over its own states (a batch without one kind leaves its term
    out).

    Args:
      input_size: length of the feature vector the predictor reads.
      hidden_sizes: the MLP's hidden ReLU widths.
      learning_rate: Adam's step size.
      delta: the decay of proximity per step, in (0, 1) (the paper's 0.95).

    Returns:
      A :class:`Proximity`. ``labels(success (M,), steps_to_end (M, T))`` gives ``(M, T)``
      targets; ``loss(params, x (B, d), target (B,), success (B,), mask (B,))``;
      ``update(state, x, target, success, mask) -> (state, loss)`` one Adam step.

    Raises:
      ValueError: for a bad size, width, rate or ``delta``.
    """
    import flax.linen as nn
    import optax

    from jaxher.networks import _MLP

    if not (is_int(input_size) and input_size >= 1):
        raise ValueError(f"input_size must be a positive int, got {input_size!r}")
    hidden_sizes = tuple(hidden_sizes)
    if not hidden_sizes or not all(is_int(h) and h >= 1 for h in hidden_sizes):
        raise ValueError(f"hidden_sizes must be positive ints, got {hidden_sizes!r}")
    if not (is_finite_number(learning_rate) and learning_rate > 0):
        raise ValueError(f"learning_rate must be a number > 0, got {learning_rate!r}")
    if not (is_finite_number(delta) and 0 < delta < 1):
        raise ValueError(f"delta must lie in (0, 1), got {delta!r}")
    delta = float(delta)

    class _Net(nn.Module):
        @nn.compact
        def __call__(self, x):
            return jax.nn.sigmoid(_MLP(hidden_sizes, 1)(x))[..., 0]

    net, opt = _Net(), optax.adam(learning_rate)

    def init(key: jax.Array) -> ProximityState:
        params = net.init(key, jnp.zeros((1, input_size), jnp.float32))
        return ProximityState(params, opt.init(params), jnp.zeros((), jnp.int32))

    def predict(params: Any, x: jax.Array) -> jax.Array:
        return net.apply(params, x)

    def labels(success: jax.Array, steps_to_end: jax.Array) -> jax.Array:
        target = jnp.power(delta, steps_to_end.astype(jnp.float32))
        return jnp.where(success[:, None], target, 0.0)

    def loss(params, x, target, success, mask):
        p = predict(params, x)
        s, f = mask & success, mask & ~success
        term = lambda err, m: jnp.sum(jnp.where(m, err, 0.0)) / jnp.maximum(m.sum(), 1)
        return 0.5 * term((p - target) ** 2, s) + 0.5 * term(p**2, f)

    def update(state: ProximityState, x, target, success, mask):
        value, grads = jax.value_and_grad(loss)(state.params, x, target, success, mask)
        updates, opt_state = opt.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        return ProximityState(params, opt_state, state.updates + 1), value

    return Proximity(init, predict, labels, loss, update, delta)


class ProximityData(NamedTuple):
    """Transition trajectories and their proximity labels (M trajectories of T + 1 states)."""

    features: jax.Array  # (M, T + 1, d) float32, the predictor's input at each state
    target: jax.Array  # (M, T + 1) float32, delta^(steps to the transition's end), or 0
    success: jax.Array  # (M,) bool, the skill succeeded after the transition
    mask: jax.Array  # (M, T + 1) bool, states up to the transition's end


def proximity_data(
    env: Any,
    before: Sequence[Skill],
    skill: Skill,
    proximity: Proximity,
    features: Callable[[Obs], jax.Array],
    key: jax.Array,
    n: int,
    *,
    transition: Transition | None = None,
    time_limit: int | None = None,
    noise: float = 0.3,
) -> ProximityData:
    """Runs ``before`` (naive stitching), a transition, then ``skill``, in ``n`` envs.

    The transition is ``transition``'s policy with Gaussian action noise ``noise``, or,
    when None, uniform random actions for ``time_limit`` steps (the first round). Its
    states are labelled by whether ``skill`` then succeeded (:func:`make_proximity`).

    Returns:
      The :class:`ProximityData`. Jit it with ``n`` (and the functions) static.
    """
    T = transition.time_limit if transition is not None else time_limit
    _check_limit("the transition's", T)
    k_reset, k_noise = jax.random.split(key)
    batching = default_batching(env)
    env_step = over_envs(env.step, batching)
    state = _after(env, before, k_reset, n)
    ready = (lambda o: jnp.zeros((), bool)) if transition is None else transition.ready

    def body(carry, k):
        s, ended = carry
        if transition is None:
            a = jax.random.uniform(k, (n, env.action_size), minval=-1.0, maxval=1.0)
        else:
            a = jax.vmap(transition.act)(s.obs)
            a = jnp.clip(a + noise * jax.random.normal(k, a.shape), -1.0, 1.0)
        new = select_envs(~ended, env_step(s, a), s)
        ended = ended | jax.vmap(ready)(new.obs).astype(bool)
        return (new, ended), (jax.vmap(features)(new.obs), ended)

    first = jax.vmap(features)(state.obs)
    ended0 = jax.vmap(ready)(state.obs).astype(bool)
    (state, _), (feats, ended) = jax.lax.scan(body, (state, ended0), jax.random.split(k_noise, T))
    feats = jnp.concatenate([first[None], feats]).swapaxes(0, 1)  # (n, T + 1, d)
    ended = jnp.concatenate([ended0[None], ended]).swapaxes(0, 1)  # (n, T + 1)
    # the transition ends at its first ready state, or at T
    end = jnp.where(ended.any(1), jnp.argmax(ended, axis=1), T)
    t = jnp.arange(T + 1)
    mask = t[None, :] <= end[:, None]
    success = _to_end(make_chain(env, [skill]), state).succeeded[:, 0]
    target = proximity.labels(success, end[:, None] - t[None, :])
    return ProximityData(feats, jnp.where(mask, target, 0.0), success, mask)


def _after(env: Any, before: Sequence[Skill], key: jax.Array, n: int) -> State:
    """``n`` composite envs reset and run through ``before`` (naive stitching)."""
    state = over_envs(env.reset, default_batching(env))(jax.random.split(key, n))
    if not before:
        return state
    return _to_end(make_chain(env, before), state).env


def _to_end(chain: Chain, env_state: State) -> ChainState:
    """``chain`` run from the composite envs' states ``env_state`` for its whole length."""
    return jax.lax.fori_loop(0, chain.length, lambda _, c: chain.step(c), chain.init(env_state))


def _obs_and_goal(obs: Obs) -> jax.Array:
    """The composite observation and its desired goal side by side: what a transition
    policy observes and the proximity predictor reads by default."""
    return jnp.concatenate([obs["observation"], obs["desired_goal"]])


class TransitionEnv(GoalEnv):
    """The transition into a skill as a goal env, for :func:`jaxher.make_train`.

    ``reset`` runs the skills before it (naive stitching) from the composite env's reset;
    ``step`` steps the composite env. The policy observes the composite observation and
    its desired goal side by side; the achieved goal is ``(P(s_{t+1}), P(s_t))`` and the
    reward its difference, ``P(s_{t+1}) - P(s_t)`` (Lee et al., 2019, Eq. 3), which
    ``compute_reward`` reads off the achieved goal alone. The desired goal ``(1, 0)`` is
    a constant: train with ``replay.strategy = "none"`` (relabelling a proximity is
    meaningless). Success: ``P(s) >= ready``.
    """

    @dataclasses.dataclass(frozen=True)
    class Config:
        """Options of a transition env.

        Attributes:
          episode_length: the transition's time limit.
          ready: the proximity at which the transition counts as done.
        """

        episode_length: int
        ready: float

    def __init__(self, env, before, proximity, params, features, config: Config):
        super().__init__(config)
        self.env, self.before = env, tuple(before)
        self._proximity, self._params, self._features = proximity, params, features
        probe = jax.eval_shape(env.reset, jax.random.key(0)).obs
        self._obs_size = probe["observation"].shape[-1] + probe["desired_goal"].shape[-1]
        self._action_size = env.action_size

    @property
    def observation_size(self) -> int:
        return self._obs_size

    @property
    def goal_size(self) -> int:
        return 2

    @property
    def action_size(self) -> int:
        return self._action_size

    @property
    def episode_length(self) -> int:
        return self.config.episode_length

    @property
    def backend(self) -> str:
        return getattr(self.env, "backend", "jax")

    def compute_reward(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        """``P(s_{t+1}) - P(s_t)``, read off the achieved goal; the desired goal is unused."""
        del desired_goal
        return (achieved_goal[..., 0] - achieved_goal[..., 1]).astype(jnp.float32)

    def compute_success(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        del desired_goal
        return (achieved_goal[..., 0] >= self.config.ready).astype(jnp.float32)

    def proximity(self, obs: Obs) -> jax.Array:
        """``P`` of one composite env's observation."""
        return self._proximity.predict(self._params, self._features(obs))

    def _state(self, inner: State, previous: jax.Array, steps: jax.Array) -> State:
        p = self.proximity(inner.obs)
        ag = jnp.stack([p, previous]).astype(jnp.float32)
        o = _obs_and_goal(inner.obs)
        g = jnp.asarray([1.0, 0.0], jnp.float32)
        return State(
            pipeline_state=inner,
            obs=goal_obs(o.astype(jnp.float32), ag, g),
            reward=self.compute_reward(ag, g),
            done=jnp.zeros((), jnp.float32),
            metrics={},
            info={"is_success": self.compute_success(ag, g), "steps": steps},
        )

    def reset(self, rng: jax.Array, task: jax.Array | None = None) -> State:
        """The composite env reset and run through the skills before the transition."""
        if task is not None:
            raise ValueError("a transition env takes no task vectors (task_space is None)")
        inner = jax.tree.map(lambda x: x[0], _after(self.env, self.before, rng, 1))
        return self._state(inner, self.proximity(inner.obs), jnp.zeros((), jnp.int32))

    def step(self, state: State, action: jax.Array) -> State:
        inner = self.env.step(state.pipeline_state, action)
        return self._state(inner, state.obs["achieved_goal"][0], state.info["steps"] + 1)


def transition_from_policy(
    policy: Any, tenv: TransitionEnv, time_limit: int | None = None
) -> Transition:
    """A :class:`Transition` from a policy trained on ``tenv`` (its observation and proximity;
    ready at ``tenv.config.ready``; ``time_limit`` defaults to ``tenv``'s)."""
    from jaxher import pretrained

    limit = tenv.episode_length if time_limit is None else time_limit
    _check_limit("the transition's", limit)
    g = jnp.asarray([1.0, 0.0], jnp.float32)

    def act(obs: Obs) -> jax.Array:
        return pretrained.act(policy, _obs_and_goal(obs), g)

    ready = lambda obs: tenv.proximity(obs) >= tenv.config.ready
    return Transition(act, ready, int(limit))


def train_transition(
    env: Any,
    skills: Sequence[Skill],
    k: int,
    key: jax.Array,
    *,
    features: Callable[[Obs], jax.Array] | None = None,
    config: Any = None,
    rounds: int = 2,
    time_limit: int = 20,
    ready: float = 0.9,
    episodes_per_round: int = 256,
    proximity_steps: int = 200,
    proximity_batch: int = 256,
    proximity_options: dict | None = None,
) -> tuple[Transition, dict[str, list]]:
    """Trains the transition into ``skills[k]`` (``k >= 1``) in ``rounds`` rounds.

    Each round collects ``episodes_per_round`` transitions (random actions in the first
    round, the current policy with noise after), fits the proximity predictor on every
    round's data so far, and trains a fresh transition policy on the :class:`TransitionEnv`
    of that predictor with ``config`` (a :class:`jaxher.Config`; its ``train.epochs``
    epochs; ``replay.strategy`` set to ``"none"``). Each round's learner compiles anew: its
    env holds that round's predictor.

    Args:
      env: the composite goal env; skills: the chain's skills; k: the skill to enter.
      key: PRNG key.
      features: ``obs -> (d,)``, the predictor's input; default: observation and desired
        goal side by side.
      config: the learner's configuration (default: ``jaxher.Config()``).
      rounds, time_limit, ready, episodes_per_round, proximity_steps, proximity_batch:
        the schedule; proximity_options: keyword options of :func:`make_proximity`.

    Returns:
      ``(transition, history)``: the last round's :class:`Transition`; per round the
      proximity loss, the skill's success after the round's transitions, the transition
      env's test success.

    Raises:
      ValueError: ``k`` not in ``1..len(skills) - 1``, a bad schedule.
    """
    from jaxher import pretrained
    from jaxher.config import Config, with_overrides
    from jaxher.train import make_train

    skills = tuple(skills)
    if not (is_int(k) and 1 <= k < len(skills)):
        raise ValueError(f"k must be in 1..{len(skills) - 1} (a skill after the first), got {k!r}")
    schedule = {"rounds": rounds, "episodes_per_round": episodes_per_round,
                "proximity_steps": proximity_steps, "proximity_batch": proximity_batch}  # fmt: skip
    for name, v in schedule.items():
        if not (is_int(v) and v >= 1):
            raise ValueError(f"{name} must be a positive int, got {v!r}")
    _check_limit("the transition's", time_limit)
    if not (is_finite_number(ready) and 0 < ready <= 1):
        raise ValueError(f"ready must lie in (0, 1], got {ready!r}")
    features = features or _obs_and_goal
    cfg = with_overrides(config or Config(), {"replay.strategy": "none"})
    d = jax.eval_shape(lambda k: features(env.reset(k).obs), jax.random.key(0)).shape[-1]
    prox = make_proximity(d, **(proximity_options or {}))
    k_p, key = jax.random.split(key)
    pstate = prox.init(k_p)
    before, target = skills[:k], skills[k]

    def collect_round(key: jax.Array, tr: Transition | None) -> ProximityData:
        return proximity_data(env, before, target, prox, features, key, episodes_per_round,
                              transition=tr, time_limit=time_limit)  # fmt: skip

    collect = jax.jit(collect_round, static_argnums=1)
    fit = jax.jit(prox.update)
    pools: list[ProximityData] = []
    transition, history = None, {"proximity_loss": [], "skill_success": [], "test_success": []}
    for _ in range(rounds):
        k_c, k_f, k_t, key = jax.random.split(key, 4)
        data = collect(k_c, transition)
        history["skill_success"].append(float(data.success.mean()))
        pools.append(data)
        x = jnp.concatenate([p.features.reshape(-1, d) for p in pools])
        tgt = jnp.concatenate([p.target.reshape(-1) for p in pools])
        suc = jnp.concatenate([jnp.broadcast_to(p.success[:, None], p.mask.shape).reshape(-1)
                               for p in pools])  # fmt: skip
        msk = jnp.concatenate([p.mask.reshape(-1) for p in pools])
        for kk in jax.random.split(k_f, proximity_steps):
            i = jax.random.randint(kk, (proximity_batch,), 0, x.shape[0])
            pstate, value = fit(pstate, x[i], tgt[i], suc[i], msk[i])
        history["proximity_loss"].append(float(value))
        tenv = TransitionEnv(env, before, prox, pstate.params, features,
                             TransitionEnv.Config(time_limit, float(ready)))  # fmt: skip
        trainer = make_train(cfg, tenv)
        state, metrics = jax.jit(trainer.train)(k_t)
        history["test_success"].append(float(metrics["test_success_rate"][-1]))
        meta = pretrained.policy_meta(cfg, trainer.derived)
        policy = pretrained.Policy(state.learner.actor, state.stats, meta)
        transition = transition_from_policy(policy, tenv)
    return transition, history
