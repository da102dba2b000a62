"""What an SB3 user would run on FetchPush: sb3-contrib's TQC + HER on a CPU, resumable.

    taskset -c 0 python benchmarks/sb3_tqc.py --run-dir runs/sb3-tqc-fetchpush

Trains sb3-contrib's TQC (Kuznetsov et al., 2020) with SB3's ``HerReplayBuffer`` on
gymnasium-robotics' C MuJoCo ``FetchPush-v4``, one env in one process, with the
hyperparameters that rl-baselines3-zoo 2.9.2 lists for FetchPush (``hyperparams/tqc.yml``):
batch 2048, buffer 1e6, gamma 0.95, Adam 1e-3, tau 0.05, critics and actor 3 x 512, two
critics of 25 quantiles (TQC's default, 2 dropped per net), entropy coefficient learned,
one gradient step an env step after 100 random steps, HER "future" with k = 4; no
observation normalisation (the zoo sets none for this task).

Every ``--eval-every`` env steps the clock stops while ``--eval-episodes`` deterministic test
episodes run on a separate env; the run stops at ``--target`` test success or after
``--time-budget`` seconds of training in all. Training seconds are wall-clock seconds inside
``learn`` without evaluations and saves; process CPU seconds are kept beside them.

Resumable: at every evaluation, and on SIGINT / SIGTERM at the next env step, the model, its
replay buffer and the curve are saved in ``--run-dir``; running the same command again
continues from there (SB3 marks the episode in progress as ended). The replay buffer is saved
as its filled rows only (``replay.npz``, a few MB where SB3's own pickle of the 1e6-row buffer
is ~300 MB), so a run directory can be moved between machines. Results are rewritten
after every evaluation: ``<out>/sb3-tqc-her-<env>-seed<seed>-cpu.json`` / ``.md``, with the
time to each success level beside jaxher's (read from ``--ours``, a ``benchmarks/train.py``
results file).

Needs ``pip install -e ".[sb3]"`` (torch, stable-baselines3, sb3-contrib).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("JAX_PLATFORMS", "cpu")  # the metadata helpers import JAX

from benchmarks import _common

HYPERPARAMETERS = {
    "policy": "MultiInputPolicy",
    "buffer_size": 1_000_000,
    "batch_size": 2048,
    "gamma": 0.95,
    "learning_rate": 1e-3,
    "tau": 0.05,
    "n_sampled_goal": 4,
    "goal_selection_strategy": "future",
    "net_arch": [512, 512, 512],
    "n_critics": 2,
}
"""rl-baselines3-zoo 2.9.2, ``hyperparams/tqc.yml``, ``FetchPush-v1`` (TQC's defaults for
the rest: learning_starts 100, train_freq 1, gradient_steps 1, ent_coef "auto",
n_quantiles 25, top_quantiles_to_drop_per_net 2)."""

LEVELS = (0.2, 0.5, 0.8, 0.9, 0.95)
"""Success levels whose first time is reported."""

DEFAULT_OURS = (
    _common.REPO_ROOT
    / "benchmarks"
    / "results"
    / "train-fetchpush-her-fast-n512-warp-nvidia-h100-80gb-hbm3.json"
)


def _args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="FetchPush-v4", help="a gymnasium-robotics id")
    p.add_argument("--run-dir", required=True, help="model, replay buffer and curve (resumed)")
    p.add_argument("--time-budget", type=float, default=6 * 3600.0, help="training s in all")
    p.add_argument("--target", type=float, default=0.95, help="stop at this test success")
    p.add_argument("--eval-every", type=int, default=25_000, help="env steps")
    p.add_argument("--eval-episodes", type=int, default=100)
    p.add_argument(
        "--save-every", type=float, default=1800.0, help="training s between saves (resume)"
    )
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ours", default=str(DEFAULT_OURS), help="a benchmarks/train.py JSON")
    p.add_argument("--out", default=str(_common.REPO_ROOT / "benchmarks" / "results"))
    p.add_argument(
        "--probe-threads",
        action="store_true",
        help="first time 20 gradient steps at 1 and at 2 torch threads (kept in the results)",
    )
    args = p.parse_args(argv)
    for name in ("time_budget", "save_every"):
        if not getattr(args, name) > 0:
            p.error(f"--{name.replace('_', '-')} must be > 0, got {getattr(args, name)}")
    if not 0 < args.target <= 1:
        p.error(f"--target must be in (0, 1], got {args.target}")
    for name in ("eval_every", "eval_episodes", "threads"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    return args


def _save_buffer(buf, path: Path) -> None:
    """The filled rows of an SB3 replay buffer, and its scalars, to ``path`` (``.npz``)."""
    import pickle

    import numpy as np

    rows = buf.buffer_size if buf.full else buf.pos
    arrays, scalars = {}, {}
    for key, value in vars(buf).items():
        if key == "env":
            continue
        if isinstance(value, dict) and all(isinstance(v, np.ndarray) for v in value.values()):
            for k, v in value.items():
                arrays[f"{key}/{k}"] = v[:rows]
        elif isinstance(value, np.ndarray) and value.ndim and len(value) == buf.buffer_size:
            arrays[key] = value[:rows]
        else:
            scalars[key] = value
    arrays["__scalars__"] = np.frombuffer(pickle.dumps(scalars), dtype=np.uint8)
    with open(path, "wb") as f:
        np.savez_compressed(f, **arrays)


def _load_buffer(buf, path: Path) -> None:
    """Fills ``buf`` (a freshly made buffer of the same sizes) from :func:`_save_buffer`'s
    file, then ends the episode in progress as SB3's ``load_replay_buffer`` does."""
    import pickle

    import numpy as np

    with np.load(path, allow_pickle=True) as data:
        scalars = pickle.loads(data["__scalars__"].tobytes())
        for name in data.files:
            if name == "__scalars__":
                continue
            key, _, sub = name.partition("/")
            target = getattr(buf, key)[sub] if sub else getattr(buf, key)
            target[: len(data[name])] = data[name]
    for key, value in scalars.items():
        setattr(buf, key, value)
    buf.truncate_last_trajectory()


def _make_env(env_id: str, seed: int):
    import gymnasium as gym
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    if env_id not in gym.registry:
        known = sorted(k for k in gym.registry if k.startswith("Fetch"))
        raise SystemExit(f"--env {env_id!r} is not registered; known: {', '.join(known)}")
    env = gym.make(env_id)
    env.reset(seed=seed)
    return env


def _evaluate(model, env, episodes: int) -> float:
    """Deterministic test success rate over ``episodes`` episodes."""
    successes = 0.0
    for _ in range(episodes):
        obs, _ = env.reset()
        info: dict = {}
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        successes += float(info.get("is_success", 0.0))
    return successes / episodes


def first_at(curve, level: float):
    """The first point of ``curve`` whose test success is at or above ``level`` (None when
    never)."""
    for point in curve:
        if point["test_success"] >= level:
            return point
    return None


def _ours(path: str) -> dict | None:
    """jaxher's curve from a ``benchmarks/train.py`` results file: seconds and env steps a
    seed at each epoch, median test success of the seeds."""
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    run = d["runs"][0]
    curve = [
        {
            "train_s": p["wall_s"],
            "env_steps": p["env_steps_per_seed"],
            "test_success": p["test_success_median"],
        }
        for p in run["curve"]
    ]
    return {
        "file": os.path.relpath(path, _common.REPO_ROOT),
        "device": d["device"]["device_kind"],
        "seeds": len(run["curve"][0]["test_success_per_seed"]),
        "curve": curve,
    }


def _levels(payload) -> list[dict]:
    rows = []
    ours = payload.get("ours")
    for level in LEVELS:
        mine = first_at(payload["curve"], level)
        theirs = first_at(ours["curve"], level) if ours else None
        rows.append(
            {
                "level": level,
                "sb3_train_s": mine and mine["train_s"],
                "sb3_env_steps": mine and mine["env_steps"],
                "ours_train_s": theirs and theirs["train_s"],
                "ours_env_steps": theirs and theirs["env_steps"],
                "ratio": (mine["train_s"] / theirs["train_s"]) if mine and theirs else None,
            }
        )
    return rows


def _markdown(payload) -> str:
    total = payload.get("clock", {}).get("train_s", 0.0)
    ours = payload.get("ours")
    lines = [
        f"# sb3-contrib TQC + HER on {payload['env']} (CPU, {payload['threads']} torch thread(s))",
        "",
        f"Command: `{payload['command']}`  ",
        f"Versions: {payload['versions']}  ",
        f"Host: {payload['device']['host_cpu']}, {payload['device']['host_cpu_count']} logical "
        f"CPUs, affinity {payload['device'].get('cpu_affinity')}  ",
        f"Status: {payload['status']}; {total:,.0f} s of training so far, "
        f"{len(payload['segments'])} invocation(s)",
        "",
        f"Hyperparameters (rl-baselines3-zoo 2.9.2, FetchPush): {payload['hyperparameters']}",
        "",
    ]
    if payload.get("thread_probe"):
        probe = payload["thread_probe"]
        lines += [
            "Gradient step (batch 2048) at 1 and 2 torch threads on this host: "
            + ", ".join(f"{k} thread(s) {v * 1e3:.1f} ms" for k, v in probe.items()),
            "",
        ]
    lines += [
        "First time at each test-success level"
        + (
            f", beside jaxher's median of {ours['seeds']} seeds ({ours['device']}, "
            f"`{ours['file']}`)"
            if ours
            else ""
        )
        + ":",
        "",
        _common.markdown_table(
            [
                "success",
                "SB3 training s",
                "SB3 env steps",
                "jaxher s",
                "jaxher env steps a seed",
                "ratio (s)",
            ],
            [
                [
                    f"{r['level']:.2f}",
                    "not yet" if r["sb3_train_s"] is None else f"{r['sb3_train_s']:,.0f}",
                    "" if r["sb3_env_steps"] is None else f"{r['sb3_env_steps']:,}",
                    "" if r["ours_train_s"] is None else f"{r['ours_train_s']:.1f}",
                    "" if r["ours_env_steps"] is None else f"{r['ours_env_steps']:,.0f}",
                    (f"> {total / r['ours_train_s']:,.0f}x (bound)" if r["ours_train_s"] else "")
                    if r["ratio"] is None
                    else f"{r['ratio']:,.0f}x",
                ]
                for r in _levels(payload)
            ],
        ),
        "",
        _common.markdown_table(
            ["training s", "env steps", "test success", "env steps/s so far", "CPU s"],
            [
                [
                    f"{p['train_s']:,.0f}",
                    f"{p['env_steps']:,}",
                    f"{p['test_success']:.2f}",
                    f"{p['env_steps'] / p['train_s']:,.1f}",
                    f"{p['cpu_s']:,.0f}",
                ]
                for p in payload["curve"]
            ],
        ),
        "",
        f"Test success over {payload['eval_episodes']} deterministic episodes every "
        f"{payload['eval_every']:,} env steps; training seconds exclude evaluations and saves.",
    ]
    return "\n".join(lines)


def _probe_threads(make_model) -> dict[str, float]:
    """Seconds a gradient step at 1 and 2 torch threads (20 steps each, after 3 warm-up), on a
    throwaway model whose buffer holds two batches of random env steps."""
    import torch

    pinned = os.sched_getaffinity(0)
    os.sched_setaffinity(0, range(os.cpu_count() or 1))  # two threads need two cores
    model = make_model()
    model.learning_starts = 10**9  # random actions only: fills the buffer, trains nothing
    model.learn(total_timesteps=2 * model.batch_size)
    out = {}
    for threads in (1, 2):
        torch.set_num_threads(threads)
        model.train(gradient_steps=3, batch_size=model.batch_size)
        t0 = time.perf_counter()
        model.train(gradient_steps=20, batch_size=model.batch_size)
        out[str(threads)] = (time.perf_counter() - t0) / 20
    os.sched_setaffinity(0, pinned)
    return out


def main(argv=None) -> int:
    args = _args(argv)
    import torch
    from sb3_contrib import TQC
    from stable_baselines3 import HerReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(args.threads)
    run_dir = Path(args.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    model_path, buffer_path, state_path = (
        run_dir / "model.zip",
        run_dir / "replay.npz",
        run_dir / "state.json",
    )
    h = HYPERPARAMETERS

    def make_model(env):
        return TQC(
            h["policy"],
            env,
            buffer_size=h["buffer_size"],
            batch_size=h["batch_size"],
            gamma=h["gamma"],
            learning_rate=h["learning_rate"],
            tau=h["tau"],
            replay_buffer_class=HerReplayBuffer,
            replay_buffer_kwargs={
                "n_sampled_goal": h["n_sampled_goal"],
                "goal_selection_strategy": h["goal_selection_strategy"],
            },
            policy_kwargs={"net_arch": h["net_arch"], "n_critics": h["n_critics"]},
            seed=args.seed,
            device="cpu",
            verbose=0,
        )

    train_env = _make_env(args.env, args.seed)
    eval_env = _make_env(args.env, args.seed + 10_000)
    name = f"sb3-tqc-her-{args.env}-seed{args.seed}".lower()  # write_results adds "-cpu"
    if state_path.exists():
        payload = json.loads(state_path.read_text())
        if payload["env"] != args.env or payload["seed"] != args.seed:
            raise SystemExit(
                f"{run_dir} holds a run of {payload['env']} seed {payload['seed']}, not "
                f"{args.env} seed {args.seed}"
            )
        if payload["status"] in ("reached the target", "time budget spent"):
            print(f"{run_dir}: {payload['status']}; nothing to do", flush=True)
            return 0
        model = TQC.load(model_path, env=train_env, device="cpu")
        _load_buffer(model.replay_buffer, buffer_path)  # the episode in progress is ended
        print(f"resumed {run_dir} at {model.num_timesteps:,} env steps", flush=True)
    else:
        model = make_model(train_env)
        payload = _common.metadata(
            benchmark="sb3_tqc",
            env=args.env,
            seed=args.seed,
            threads=args.threads,
            eval_every=args.eval_every,
            eval_episodes=args.eval_episodes,
            target=args.target,
            time_budget=args.time_budget,
            hyperparameters=h,
            curve=[],
            segments=[],
            status="running",
        )
        payload["versions"].update(
            _common.versions(
                ("torch", "stable-baselines3", "sb3-contrib", "gymnasium", "gymnasium-robotics")
            )
        )
    payload["ours"] = _ours(args.ours)
    if args.probe_threads:
        payload["thread_probe"] = _probe_threads(
            lambda: make_model(_make_env(args.env, args.seed + 20_000))
        )
        print(f"thread probe: {payload['thread_probe']}", flush=True)
        torch.set_num_threads(args.threads)
    clock = payload.setdefault("clock", {"train_s": 0.0, "cpu_s": 0.0})  # all invocations
    train_s0 = clock["train_s"]
    segment = {
        "date": _common.metadata()["date"],
        "start_env_steps": int(model.num_timesteps),
        "command": _common.command_line(),
        "device": _common.device_info(),
    }
    payload["segments"].append(segment)
    stop = {"signal": None}

    def _on_signal(signum, _frame):
        stop["signal"] = signal.Signals(signum).name

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)

    def save(status: str) -> None:
        payload["status"] = status
        segment["end_env_steps"] = int(model.num_timesteps)
        # written beside, then renamed: a save cut short leaves the previous one whole
        model.save(run_dir / "model.next.zip")
        _save_buffer(model.replay_buffer, run_dir / "replay.next.npz")
        (run_dir / "model.next.zip").replace(model_path)
        (run_dir / "replay.next.npz").replace(buffer_path)
        tmp = state_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(payload, indent=1))
        tmp.replace(state_path)
        payload["levels"] = _levels(payload)
        _common.write_results(args.out, name, payload, _markdown(payload))

    class _Clock(BaseCallback):
        """Counts training seconds; evaluates, saves and stops."""

        def __init__(self):
            super().__init__()
            self.train_s, self.cpu_s = clock["train_s"], clock["cpu_s"]
            self.t0, self.c0 = time.perf_counter(), time.process_time()
            self.next_eval = (model.num_timesteps // args.eval_every + 1) * args.eval_every
            self.last_save = self.train_s

        def _tick(self):
            now, cpu = time.perf_counter(), time.process_time()
            self.train_s += now - self.t0
            self.cpu_s += cpu - self.c0
            self.t0, self.c0 = now, cpu
            clock.update(train_s=self.train_s, cpu_s=self.cpu_s)
            segment["train_s"] = self.train_s - train_s0

        def _on_step(self) -> bool:
            self._tick()  # microseconds beside a gradient step of this size
            if stop["signal"]:
                save(f"stopped by {stop['signal']} at {self.num_timesteps:,} env steps")
                return False
            out_of_time = self.train_s >= args.time_budget
            if self.num_timesteps < self.next_eval and not out_of_time:
                if self.train_s - self.last_save >= args.save_every:
                    save("running")
                    self.last_save = self.train_s
                    self.t0, self.c0 = time.perf_counter(), time.process_time()
                return True
            if self.num_timesteps >= self.next_eval:
                self.next_eval += args.eval_every
            success = _evaluate(self.model, eval_env, args.eval_episodes)
            payload["curve"].append(
                {
                    "train_s": self.train_s,
                    "cpu_s": self.cpu_s,
                    "env_steps": int(self.num_timesteps),
                    "test_success": success,
                }
            )
            reached = success >= args.target
            save(
                "reached the target"
                if reached
                else ("time budget spent" if out_of_time else "running")
            )
            self.last_save = self.train_s
            print(
                f"  {self.train_s:8.0f} s  {self.num_timesteps:9,d} steps  success {success:.2f}",
                flush=True,
            )
            self.t0, self.c0 = time.perf_counter(), time.process_time()
            return not (reached or out_of_time)

    model.learn(total_timesteps=10**9, callback=_Clock(), reset_num_timesteps=False)
    print(_markdown(payload))
    return 0


if __name__ == "__main__":
    sys.exit(main())
