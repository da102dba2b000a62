"""The reference-style CPU setup: Stable-Baselines3 DDPG + HER on gymnasium-robotics.

    python benchmarks/sb3_her.py --env FetchPush-v4 --time-budget 300 --threads 4

Trains SB3's DDPG with its ``HerReplayBuffer`` on the C MuJoCo env of gymnasium-robotics,
one env in one process (the way most papers' baselines run per worker), with the
hyperparameters of the HER reference for one MPI worker (baselines ``her/experiment/
config.py``, as in :mod:`jaxher.config`) wherever SB3 has them:

- actor and critic 3 x 256 ReLU, Adam 1e-3, batch 256, buffer 1e6, gamma 0.98
  (``1 - 1 / T``), soft target update tau 0.05 (polyak 0.95);
- a cycle = 2 episodes, then 40 gradient steps (``train_freq=(2, "episode")``);
- HER "future" relabelling with k = 4 (relabelled fraction 0.8);
- observations and goals normalised by running statistics, clipped at 5 (``VecNormalize``
  on the three dict keys; SB3 normalises at sampling time, like the reference);
- Gaussian exploration noise of std 0.2.

SB3 has no ``random_eps`` (the reference's 30 % of uniformly random actions) and no
``action_l2`` penalty; those two differ. Every ``--eval-every`` seconds of *training*
wall-clock the clock stops while ``--eval-episodes`` deterministic test episodes run on a
separate env with the same normalisation, so the curve's seconds are training time only
(evaluation excluded, which flatters this side). Results are rewritten after every
evaluation: ``<out>/sb3-her-<env>-seed<seed>-cpu.json`` / ``.md``.

Needs ``torch``, ``stable-baselines3``, ``gymnasium``, ``gymnasium-robotics`` and
``mujoco`` (``pip install -e ".[sb3]"``). Runs on the CPU only (``device="cpu"``), and never
touches JAX's GPU backend, so it can run beside a GPU job on the same machine
(``benchmarks/side_by_side.py``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
# The metadata helpers import JAX: keep it off the GPU that a side-by-side job is using.
os.environ.setdefault("JAX_PLATFORMS", "cpu")

from benchmarks import _common

HYPERPARAMETERS = {
    "net_arch": [256, 256, 256],
    "learning_rate": 1e-3,
    "batch_size": 256,
    "buffer_size": 1_000_000,
    "gamma": 0.98,
    "tau": 0.05,
    "episodes_per_cycle": 2,
    "gradient_steps": 40,
    "n_sampled_goal": 4,
    "goal_selection_strategy": "future",
    "noise_std": 0.2,
    "normalize_clip": 5.0,
    "learning_starts": 1000,
}


def _args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="FetchPush-v4", help="a gymnasium-robotics id")
    p.add_argument("--time-budget", type=float, default=300.0, help="training seconds")
    p.add_argument("--eval-every", type=float, default=30.0, help="training seconds")
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--threads", type=int, default=4, help="torch intra-op threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=str(_common.REPO_ROOT / "benchmarks" / "results"))
    p.add_argument("--json-only", action="store_true", help="skip the Markdown file")
    args = p.parse_args(argv)
    for name in ("time_budget", "eval_every"):
        if not getattr(args, name) > 0:
            p.error(f"--{name.replace('_', '-')} must be > 0, got {getattr(args, name)}")
    if args.eval_episodes < 1 or args.threads < 1:
        p.error(
            f"--eval-episodes and --threads must be >= 1, got {args.eval_episodes}, {args.threads}"
        )
    return args


def _make_env(env_id: str, seed: int):
    import gymnasium as gym
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    if env_id not in gym.registry:
        known = sorted(k for k in gym.registry if k.startswith(("Fetch", "Hand")))
        raise SystemExit(f"--env {env_id!r} is not registered; known: {', '.join(known)}")
    env = gym.make(env_id)
    env.reset(seed=seed)
    return env


def _evaluate(model, vec_normalize, env, episodes: int) -> float:
    """Deterministic test success rate, with the training normalisation frozen."""
    successes = 0.0
    for _ in range(episodes):
        obs, _ = env.reset()
        info: dict = {}
        done = False
        while not done:
            action, _ = model.predict(vec_normalize.normalize_obs(obs), deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        successes += float(info.get("is_success", 0.0))
    return successes / episodes


def _markdown(payload) -> str:
    rows = [
        [
            f"{r['train_s']:.0f}",
            f"{r['env_steps']:,}",
            f"{r['test_success']:.2f}",
            f"{r['env_steps_per_s']:,.0f}",
        ]
        for r in payload["curve"]
    ]
    return "\n".join(
        [
            f"# SB3 DDPG + HER on {payload['env']} (CPU, {payload['threads']} torch threads)",
            "",
            f"Command: `{payload['command']}`  ",
            f"Versions: {payload['versions']}  ",
            f"Date: {payload['date']}  ",
            f"Host: {payload['device']['host_cpu']}, {payload['device']['host_cpu_count']} "
            f"logical CPUs{'' if payload['complete'] else ' (partial run)'}",
            "",
            f"Hyperparameters: {payload['hyperparameters']}",
            "",
            _common.markdown_table(
                ["training s", "env steps", "test success", "env steps/s so far"], rows
            ),
            "",
            "Training seconds exclude the evaluation episodes. One env, one process.",
        ]
    )


def _write(args, name, payload) -> Path:
    json_path, md_path = _common.write_results(args.out, name, payload, _markdown(payload))
    if args.json_only:
        md_path.unlink()
    return json_path


def main(argv=None) -> int:
    args = _args(argv)
    import numpy as np
    import torch
    from stable_baselines3 import DDPG, HerReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    torch.set_num_threads(args.threads)
    h = HYPERPARAMETERS
    train_env = VecNormalize(
        DummyVecEnv([lambda: _make_env(args.env, args.seed)]),
        norm_obs=True,
        norm_reward=False,
        clip_obs=h["normalize_clip"],
        norm_obs_keys=["observation", "achieved_goal", "desired_goal"],
    )
    eval_env = _make_env(args.env, args.seed + 10_000)
    n_actions = train_env.action_space.shape[0]
    model = DDPG(
        "MultiInputPolicy",
        train_env,
        learning_rate=h["learning_rate"],
        buffer_size=h["buffer_size"],
        learning_starts=h["learning_starts"],
        batch_size=h["batch_size"],
        tau=h["tau"],
        gamma=h["gamma"],
        train_freq=(h["episodes_per_cycle"], "episode"),
        gradient_steps=h["gradient_steps"],
        action_noise=NormalActionNoise(np.zeros(n_actions), h["noise_std"] * np.ones(n_actions)),
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={
            "n_sampled_goal": h["n_sampled_goal"],
            "goal_selection_strategy": h["goal_selection_strategy"],
        },
        policy_kwargs={"net_arch": h["net_arch"]},
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    name = f"sb3-her-{args.env}-seed{args.seed}".lower()
    payload = _common.metadata(
        benchmark="sb3_her",
        env=args.env,
        threads=args.threads,
        seed=args.seed,
        eval_episodes=args.eval_episodes,
        hyperparameters=h,
        curve=[],
        complete=False,
    )
    payload["versions"].update(
        _common.versions(("torch", "stable-baselines3", "gymnasium", "gymnasium-robotics"))
    )

    class _Clock(BaseCallback):
        """Stops the clock for evaluations; ends training when the budget is spent."""

        def __init__(self):
            super().__init__()
            self.train_s, self.last_eval, self.t0 = 0.0, 0.0, time.perf_counter()

        def _on_step(self) -> bool:
            now = time.perf_counter()
            self.train_s += now - self.t0
            self.t0 = now
            if self.train_s - self.last_eval < args.eval_every and self.train_s < args.time_budget:
                return True
            self.last_eval = self.train_s
            success = _evaluate(self.model, train_env, eval_env, args.eval_episodes)
            steps = self.num_timesteps
            payload["curve"].append(
                {
                    "train_s": self.train_s,
                    "env_steps": steps,
                    "test_success": success,
                    "env_steps_per_s": steps / self.train_s,
                }
            )
            print(f"  {self.train_s:7.1f} s  {steps:8d} steps  success {success:.2f}", flush=True)
            _write(args, name, payload)
            self.t0 = time.perf_counter()
            return self.train_s < args.time_budget

    model.learn(total_timesteps=10**9, callback=_Clock())
    payload["complete"] = True
    json_path = _write(args, name, payload)
    print(_markdown(payload))
    print(f"wrote {json_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
