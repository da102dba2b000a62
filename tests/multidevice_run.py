"""Multi-device runs for tests/test_multidevice.py, in a process with 4 fake CPU devices.

    python tests/multidevice_run.py OUT_DIR

XLA fixes the number of host devices when JAX initialises, and the test session has
initialised it already (tests/conftest.py), so the tests run this script in a subprocess.
It trains one tiny sharded config (``train.shards = 4``, PointReach) with the Python API
on 1, 4 and 2 devices, checkpoints and resumes it, vmaps it over seeds on 2 devices, and
drives the CLI with ``--devices``; it writes what it saw to ``OUT_DIR`` (``state-<D>.npz``,
``result.json``) for the tests to check. Few programs, each compiled once: a second
compile of the same program would cost as much as the rest.
"""

from __future__ import annotations

import os
import sys

DEVICES = 4
os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={DEVICES}"
)
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:  # the test session passes its own
    os.environ["JAX_COMPILATION_CACHE_DIR"] = os.path.join(sys.argv[1], "xla-cache")
# the CLI runs compile the programs of the API runs again: make those cache hits
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"

import json  # noqa: E402
import pathlib  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402
from test_cli import TINY as CLI_TINY  # noqa: E402  (this script's folder is on sys.path)

from envs.point import PointReach  # noqa: E402
from jaxher import cli  # noqa: E402
from jaxher.checkpoint import CheckpointStore  # noqa: E402
from jaxher.config import Config, with_overrides  # noqa: E402
from jaxher.testing import TraceCounter  # noqa: E402
from jaxher.train import make_train  # noqa: E402

# CLI_TINY as a config, sharded: the same programs as the CLI's runs
CONFIG = {
    "ddpg.hidden_sizes": (16, 16),
    "replay.capacity": 2000,
    "train.num_envs": 4,
    "train.cycles_per_epoch": 2,
    "train.grad_steps_per_cycle": 2,
    "train.batch_size": 32,
    "train.n_test_episodes": 4,
    "train.epochs": 2,
    "train.shards": 4,
}
EPOCHS = 2


def _leaves(state) -> dict[str, np.ndarray]:
    flat, _ = jax.tree_util.tree_flatten_with_path(jax.device_get(state))
    return {jax.tree_util.keystr(path): np.asarray(x) for path, x in flat}


def _plain(metrics: dict) -> dict:
    return {k: float(v) for k, v in jax.device_get(metrics).items()}


def _devices_of(x: jax.Array) -> int:
    return len(x.sharding.device_set)


def _api_runs(out: pathlib.Path, result: dict) -> None:
    """1, 4 and 2 devices, same S and seed; then checkpoint / resume and seeds vmapped."""
    cfg = with_overrides(Config(), CONFIG)
    env = PointReach(PointReach.Config())
    k_init, k_run = jax.random.split(jax.random.key(0))
    runs, epoch_fns, trainers, after_one = {}, {}, {}, {}
    for d in (1, 4, 2):
        trainer = make_train(cfg, env, devices=d)
        counter = TraceCounter(trainer.run_epoch)
        run_epoch = jax.jit(counter, donate_argnums=0)
        state = jax.jit(trainer.init)(k_init)
        metrics = []
        for e in range(EPOCHS):
            state, m = run_epoch(state, jax.random.fold_in(k_run, e))
            metrics.append(_plain(m))
            if e == 0:
                after_one[d] = jax.device_get(state)
        np.savez(out / f"state-{d}.npz", **_leaves(state))
        runs[d] = {
            "metrics": metrics,
            "traces": counter.count,
            "buffer_devices": _devices_of(state.buffer.episodes.obs),
            "buffer_shape": list(state.buffer.episodes.obs.shape),
            "params_devices": _devices_of(jax.tree.leaves(state.learner.actor)[0]),
            "params_spec": str(jax.tree.leaves(state.learner.actor)[0].sharding.spec)
            if d > 1
            else None,
            "buffer_spec": str(state.buffer.episodes.obs.sharding.spec) if d > 1 else None,
        }
        epoch_fns[d], trainers[d] = (counter, run_epoch), trainer
    result["runs"] = runs

    # checkpoint after epoch 1 on 4 devices; resume on 4 (bit-identical) and on 2 devices
    ckpt = out / "ckpt"
    store = CheckpointStore(ckpt)
    state = jax.device_put(after_one[4], trainers[4].shardings)
    store.save(1, state)
    resumed = {}
    for d in (4, 2):
        template = jax.tree.map(
            lambda x, s: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s),
            jax.eval_shape(trainers[d].init, k_init),
            trainers[d].shardings,
        )
        restored = store.restore(template)
        counter, run_epoch = epoch_fns[d]
        state, m = run_epoch(restored, jax.random.fold_in(k_run, 1))
        np.savez(out / f"resumed-{d}.npz", **_leaves(state))
        resumed[d] = {
            "metrics": _plain(m),
            "traces": counter.count,
            "restored_buffer_devices": _devices_of(restored.buffer.episodes.obs),
        }
    store.close()
    result["resumed"] = resumed

    # seeds vmapped over a 2-device run: seed 0 is the loop above (train's keys are its)
    keys = jax.vmap(jax.random.key)(np.arange(2))
    _, metrics = jax.jit(jax.vmap(trainers[2].train))(keys)
    result["vmapped_seeds"] = {k: np.asarray(v).tolist() for k, v in metrics.items()}


def _errors() -> dict[str, str]:
    """The messages of what must be refused (nothing is compiled)."""
    cfg = with_overrides(Config(), CONFIG)
    env = PointReach(PointReach.Config())
    messages = {}
    for name, call in {
        "api_too_many": lambda: make_train(cfg, env, devices=DEVICES + 1),
        "api_not_dividing": lambda: make_train(cfg, env, devices=3),
    }.items():
        try:
            call()
            messages[name] = "no error"
        except ValueError as err:
            messages[name] = str(err)
    for name, argv in {
        "cli_too_many": ["--devices", str(DEVICES + 1)],
        "cli_zero": ["--devices", "0"],
        "cli_word": ["--devices", "some"],
        "cli_envs_not_dividing": ["--devices", "3"],
        "cli_shards_not_dividing": ["--devices", "4", "--set", "train.shards=2"],
    }.items():
        try:
            cli.main(["train", *CLI_TINY, *argv, "--run-dir", "/nonexistent/never-written"])
            messages[name] = "no error"
        except SystemExit as err:
            messages[name] = str(err)
    return messages


def _cli_runs(out: pathlib.Path, result: dict) -> None:
    """``--devices 4`` straight for 2 epochs; 1 epoch on 4 devices resumed on 2; eval."""
    straight, split = out / "cli-straight", out / "cli-split"
    tiny = [*CLI_TINY, "--checkpoint-every", "1"]
    codes = [
        cli.main(["train", *tiny, "--devices", "4", "--epochs", "2", "--run-dir", str(straight)]),
        cli.main(["train", *tiny, "--devices", "4", "--epochs", "1", "--run-dir", str(split)]),
        cli.main(["train", "--resume", str(split), "--devices", "2", "--epochs", "2"]),
        # 3 test episodes: not divisible by the run's 4 shards, evaluated unsharded
        cli.main(["eval", str(straight), "--episodes", "3"]),
    ]
    result["cli"] = {
        "codes": codes,
        "straight": str(straight),
        "split": str(split),
        "config": json.loads((straight / "config.json").read_text())["config"]["train"],
        "eval": json.loads((straight / "eval.json").read_text()),
    }


def main(out_dir: str) -> int:
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    result = {"local_device_count": jax.local_device_count(), "errors": _errors()}
    _api_runs(out, result)
    _cli_runs(out, result)
    (out / "result.json").write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
