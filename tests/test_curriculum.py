"""Training with a task-space teacher (``train.teacher``): its tasks drive the training
resets, its state is part of the run's state (checkpointed, resumed exactly), its metrics
are logged, and the configurations it cannot serve are refused before tracing."""

from __future__ import annotations

import json
from typing import Any, NamedTuple

import jax
import numpy as np
import pytest

import envs
from jaxher import cli, presets, runner
from jaxher.checkpoint import CheckpointStore
from jaxher.config import Config, derive, with_overrides
from jaxher.testing import TraceCounter
from jaxher.train import make_train

TINY = {
    "ddpg.hidden_sizes": (16, 16),
    "replay.capacity": 400,
    "train.num_envs": 4,
    "train.cycles_per_epoch": 3,
    "train.grad_steps_per_cycle": 2,
    "train.batch_size": 32,
    "train.n_test_episodes": 4,
    "train.epochs": 2,
}
ENV = envs.make("PointReach", episode_length=5)
# a small ALP-GMM: it fits after 6 tasks, so one epoch of 12 episodes exercises its EM
ALP_GMM = {"train.teacher": "alp_gmm",
           "train.teacher_options": (("fit_rate", 6), ("k_max", 3), ("em_iters", 5),
                                     ("kmeans_iters", 3), ("history_size", 64))}  # fmt: skip


def test_the_teachers_tasks_are_the_training_goals():
    cfg = with_overrides(Config(), {**TINY, **ALP_GMM})
    assert derive(cfg, ENV).test_rollout == "separate"  # tests: the task's own goals
    trainer = make_train(cfg, ENV)
    counter = TraceCounter(trainer.run_epoch)
    run_epoch = jax.jit(counter)
    state = trainer.init(jax.random.key(0))
    state, m = run_epoch(state, jax.random.key(1))
    state, m = run_epoch(state, jax.random.key(2))
    assert counter.count == 1
    n = 2 * 3 * 4  # epochs x cycles x envs
    assert int(m["teacher_num_tasks"]) == n
    assert {"teacher_num_components", "teacher_mean_alp", "teacher_task_spread"} <= set(m)
    # the teacher's history holds (box-normalised) the goals the buffer stored, in order
    space = ENV.task_space
    low, high = np.asarray(space.low), np.asarray(space.high)
    stored = np.asarray(state.buffer.episodes.desired_goal[:n])
    history = np.asarray(state.teacher.tasks[:n]) * (high - low) + low
    np.testing.assert_allclose(history, stored, atol=1e-5)
    # its returns are the episodes' returns: -(steps away from the goal), in [-T, 0]
    returns = np.asarray(state.teacher.returns[:n])
    assert ((returns <= 0) & (returns >= -5)).all()


def test_a_teacher_run_resumes_exactly(tmp_path):
    overrides = {**TINY, **ALP_GMM, "train.epochs": 2}
    plan = presets.resolve("PointReach", preset="smoke", seeds=2, overrides=overrides,
                           env_options={"episode_length": 5})  # fmt: skip
    quiet = dict(progress=False, log=lambda *_: None)
    whole = runner.start(plan, tmp_path / "whole", **quiet)
    runner.start(plan.with_epochs(1), tmp_path / "pieces", **quiet)
    resumed = runner.resume(tmp_path / "pieces", epochs=2, **quiet)
    for a, b in zip(jax.tree.leaves(whole.state.teacher), jax.tree.leaves(resumed.state.teacher),
                    strict=True):  # fmt: skip
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    rows = [json.loads(line) for line in (tmp_path / "pieces" / "metrics.jsonl").open()]
    assert "teacher_num_tasks" in rows[-1]["median"]


@pytest.mark.parametrize(
    "overrides, env, message",
    [
        ({"train.teacher": "sage"}, None, r"train.teacher is 'sage'; allowed: none, random"),
        ({"train.teacher": "riac", "train.teacher_options": (("fit_rate", 3),)}, None,
         r"unknown train.teacher_options 'fit_rate' for teacher 'riac'"),
        ({"train.teacher_options": (("k_max", 3),)}, None, "train.teacher is 'none'"),
        ({"train.teacher": "random", "train.test_rollout": "shared"}, None,
         "test_rollout must be 'separate' or 'auto', got 'shared'"),
        ({"train.teacher": "random", "train.shards": 2}, None, "needs train.shards = 1"),
        ({"train.teacher": "random", "train.env": "HandReach"}, "HandReach",
         "HandReach has none"),
    ],
)  # fmt: skip
def test_what_a_teacher_cannot_serve_is_refused_before_tracing(overrides, env, message):
    with pytest.raises(ValueError, match=message):
        cfg = with_overrides(Config(), {**TINY, **overrides})
        make_train(cfg, envs.make(env) if env else ENV)


def test_cli_teacher_flag_is_checked_before_anything_compiles(tmp_path):
    with pytest.raises(SystemExit, match=r"train.teacher is 'sage'"):
        cli.main(["train", "--teacher", "sage", "--run-dir", str(tmp_path / "x")])
    assert not (tmp_path / "x").exists()


class _StateBeforeTeachers(NamedTuple):
    """TrainState's fields as runs wrote them before ``train.teacher`` existed (frozen here:
    such checkpoints must keep restoring)."""

    learner: Any
    stats: Any
    buffer: Any
    sampler: Any
    epoch: Any
    episodes: Any
    grad_steps: Any


def test_checkpoints_without_a_teacher_keep_their_layout(tmp_path):
    plan = presets.resolve("PointReach", preset="smoke", overrides={**TINY, "train.epochs": 1},
                           env_options={"episode_length": 5})  # fmt: skip
    quiet = dict(progress=False, log=lambda *_: None)
    result = runner.start(plan, tmp_path / "run", **quiet)
    old = _StateBeforeTeachers(*result.state[:7])
    store = CheckpointStore(str(tmp_path / "run" / "checkpoints"))
    try:  # an older version's checkpoint of epoch 1, written in its layout
        store.quarantine(1)
        store.save(1, old)
    finally:
        store.close()
    _, _, state = runner.load(tmp_path / "run")
    assert state.teacher is None and int(state.epoch[0]) == 1
    assert runner.resume(tmp_path / "run", epochs=2, **quiet).status == "done"


def test_the_thesis_experiment_has_the_thesis_budgets_and_methods():
    from jaxher import experiments, reproduce

    exp = experiments.get("curriculum-thesis")
    assert exp.tasks == ("PandaReach", "PandaPush", "FetchReach", "FetchPush")
    for reach, push in (("PandaReach", "PandaPush"), ("FetchReach", "FetchPush")):
        assert exp.env_steps_per_seed(50, reach) == 50 * 50 * 50  # 50 epochs of 50 episodes
        assert exp.env_steps_per_seed(50, push) == 1000 * 50 * 50
        assert (exp.seeds_for(reach), exp.seeds_for(push)) == (5, 3)
        assert exp.paper[push]["alp_gmm_her"] == (0.803, None)
    want = {  # teacher, HER variant
        "her": ("none", True), "alp_gmm": ("alp_gmm", False), "riac": ("riac", False),
        "alp_gmm_her": ("alp_gmm", True), "riac_her": ("riac", True),
    }  # fmt: skip
    for method in exp.methods:
        plan = reproduce.cell_plan(exp, "FetchPush", method, seeds=3, preset="cpu", smoke=False)
        c = plan.config
        assert (c.train.teacher, c.replay.failed_final_copy) == want[method.name]
        assert c.ddpg.exploration == "ou" and c.replay.strategy == "none"
        assert c.train.n_test_episodes == 1000  # success over 1,000 ground-truth tasks
        per_epoch = c.train.cycles_per_epoch * c.train.num_envs * 50
        assert c.train.epochs * per_epoch >= exp.env_steps_per_seed(50, "FetchPush")
        assert (c.train.epochs - 1) * per_epoch < exp.env_steps_per_seed(50, "FetchPush")


def test_a_paper_figure_without_a_std_is_shown_as_given(tmp_path):
    from jaxher import experiments, reproduce

    exp = experiments.get("curriculum-thesis")
    root = tmp_path / "thesis"
    root.mkdir()
    (root / reproduce.ROOT_FILE).write_text(json.dumps({"experiment": exp.name, "smoke": False}))
    table = reproduce.write_table(str(root))
    md = (root / "table.md").read_text()
    grid = md.split("\n\n")[3]  # the table of cells
    assert "not run / 0.99 |" in grid and "not run / 0.80 |" in grid and "±" not in grid
    assert table["cells"]["FetchPush"]["her"]["paper_std"] is None


def _final_success(teacher: str, options: tuple, tmp_path) -> np.ndarray:
    """Test success of 4 seeds after 8 epochs of the CPU preset, strategy none, on a
    PointReach whose task space is 9 times the arena (8 in 9 tasks unfeasible)."""
    plan = presets.resolve(
        "PointReach", preset="cpu", seeds=4,
        overrides={"train.teacher": teacher, "train.teacher_options": options,
                   "replay.strategy": "none", "train.epochs": 8},
        env_options={"task_box": 3.0, "distance_threshold": 0.3},
    )  # fmt: skip
    result = runner.start(plan, tmp_path / teacher, progress=False, log=lambda *_: None)
    assert result.status == "done"
    return np.asarray(result.summary["final"]["test_success_rate"])


def test_alp_gmm_learns_faster_than_random_where_most_tasks_are_unfeasible(tmp_path):
    # The random teacher spends 8 in 9 episodes on goals outside the arena; ALP-GMM finds
    # the region where returns change and draws most tasks there (Portelas et al., 2019).
    # Without relabelling, only feasible goals teach. Measured on a CPU after 8 epochs:
    # seeds 0-3 random 0.06-0.16, ALP-GMM 0.58-0.75 (mean 0.67); seeds 100-107 random
    # 0.03-0.13, ALP-GMM 0.28-0.94 (mean 0.55): the margins below leave room for seed noise.
    small = (("k_max", 5), ("em_iters", 30))  # a cheaper EM: the fits are the CPU cost
    alp = _final_success("alp_gmm", small, tmp_path)
    rnd = _final_success("random", (), tmp_path)
    assert rnd.max() < 0.25, rnd  # the unfeasible tasks do stall the random teacher
    assert alp.mean() >= rnd.mean() + 0.2, (alp, rnd)
    assert np.median(alp) > rnd.max(), (alp, rnd)
