"""Published experiments as named grids of (task x method), for ``jaxher reproduce``.

    exp = jaxher.experiments.get("dtgsh-table1")
    exp.tasks, [m.name for m in exp.methods], exp.paper["FetchPush"]["dtgsh"]

Each :class:`Experiment` names its tasks, its methods (a sampler and config overrides), the
published figures, and its budget: the env steps one seed collects in the paper's run,
``epochs x cycles x episodes_per_cycle x workers x T``. :mod:`jaxher.reproduce` trains every
cell at that budget on a preset's sizes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

__all__ = ["EXPERIMENTS", "Experiment", "Method", "get", "registered"]


@dataclasses.dataclass(frozen=True)
class Method:
    """One row of an experiment: a replay sampler and config overrides.

    A method with ``stitch`` trains nothing of its own task: it chains the policies of
    other cells of the experiment (the ``her`` cells of ``skills``, seed by seed) with
    :mod:`jaxher.skills` and scores the chain in its task's env.

    Attributes:
      name: short name (the cell's directory), e.g. ``"dtgsh"``.
      label: as the paper writes it, e.g. ``"DDPG+DTGSH"``.
      sampler: :func:`jaxher.samplers.make` name.
      overrides: dotted config keys (:func:`jaxher.config.with_overrides`); for a
        stitched method, of the transition policies' learner.
      stitch: None (an ordinary cell), ``"naive"`` (skills one after the other) or
        ``"transition"`` (a transition policy trained into each skill after the first;
        Lee et al., 2019).
      skills: for ``stitch``, the tasks whose ``her`` cells give the chain's skills, in
        order.
      chain: for ``stitch``, the :data:`jaxher.skills.CHAINS` entry that builds the
        chain's skills from those policies.
      stitch_options: for ``"transition"``, keyword options of
        :func:`jaxher.skills.train_transition` (its schedule).
    """

    name: str
    label: str
    sampler: str
    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    stitch: str | None = None
    skills: tuple[str, ...] = ()
    chain: str | None = None
    stitch_options: Mapping[str, Any] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A published table: tasks x methods, the paper's figures and budget.

    Attributes:
      name: registry name, e.g. ``"dtgsh-table1"``.
      title: what the table shows, with its source.
      tasks: registered env names (the table's columns).
      methods: the rows.
      paper: ``{task: {method: (mean, std)}}`` of the final success rate (may be empty;
        ``std`` None where the source gives none).
      workers, epochs, cycles, episodes_per_cycle: the paper's run (MPI workers, epochs,
        cycles an epoch, episodes a worker collects a cycle), which fix the budget.
      test_success: what the paper's figure is (shown beside the table).
      task_epochs: tasks whose run had other than ``epochs`` epochs.
      seeds: seeds a cell of a task when ``jaxher reproduce`` is given none (default 3).
      overrides: config overrides of every cell (under the methods' own).
      task_methods: tasks whose cells are only some of the methods (default: every
        method on every task).
      heatmap: grid points an axis of each finished cell's task-space map
        (:func:`jaxher.taskmap.write`, first seed, default panels; 0: no maps).
    """

    name: str
    title: str
    tasks: tuple[str, ...]
    methods: tuple[Method, ...]
    paper: Mapping[str, Mapping[str, tuple[float, float | None]]]
    workers: int
    epochs: int = 50
    cycles: int = 50
    episodes_per_cycle: int = 2
    test_success: str = "final test success rate"
    task_epochs: Mapping[str, int] = dataclasses.field(default_factory=dict)
    seeds: Mapping[str, int] = dataclasses.field(default_factory=dict)
    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    task_methods: Mapping[str, tuple[str, ...]] = dataclasses.field(default_factory=dict)
    heatmap: int = 0

    def has(self, task: str, method: str) -> bool:
        """Whether the table has the cell (``task``, ``method``)."""
        return method in self.task_methods.get(task, tuple(m.name for m in self.methods))

    def env_steps_per_seed(self, episode_length: int, task: str | None = None) -> int:
        """The env steps of one seed's run of ``task`` in the paper, for episodes of
        ``episode_length``."""
        epochs = self.task_epochs.get(task, self.epochs)
        return epochs * self.cycles * self.episodes_per_cycle * self.workers * episode_length

    def seeds_for(self, task: str) -> int:
        """Seeds a cell of ``task`` when none are asked for (the paper's, else 3)."""
        return self.seeds.get(task, 3)

    def method(self, name: str) -> Method:
        for m in self.methods:
            if m.name == name:
                return m
        raise ValueError(
            f"unknown method {name!r} for experiment {self.name!r}; allowed: "
            f"{', '.join(m.name for m in self.methods)}"
        )

    def select(
        self, tasks: list[str] | None = None, methods: list[str] | None = None
    ) -> tuple[tuple[str, ...], tuple[Method, ...]]:
        """The cells asked for (all by default), in the table's order.

        Raises:
          ValueError: for a task or method the experiment does not have, naming its own.
        """
        for t in tasks or ():
            if t not in self.tasks:
                raise ValueError(
                    f"unknown task {t!r} for experiment {self.name!r}; allowed: "
                    f"{', '.join(self.tasks)}"
                )
        for m in methods or ():
            self.method(m)
        chosen_tasks = tuple(t for t in self.tasks if not tasks or t in tasks)
        chosen = tuple(m for m in self.methods if not methods or m.name in methods)
        return chosen_tasks, chosen


_DDPG = Method("ddpg", "DDPG", "her", {"replay.strategy": "none"})
# the curriculum thesis's learner: OU exploration, no sampling-time relabelling
_THESIS = {"ddpg.exploration": "ou", "replay.strategy": "none"}
_HER = Method("her", "DDPG+HER", "her")

EXPERIMENTS: dict[str, Experiment] = {
    "dtgsh-table1": Experiment(
        name="dtgsh-table1",
        title=(
            "Final mean success rate after 50 epochs of 16 CPU workers (Dai et al., "
            "Diversity-based Trajectory and Goal Selection with Hindsight Experience Replay, "
            "PRICAI 2021, Table 1)"
        ),
        tasks=(
            "FetchPush",
            "FetchPickAndPlace",
            "HandManipulateEggFull",
            "HandManipulateBlockRotateXYZ",
            "HandManipulatePenRotate",
        ),
        methods=(
            _DDPG,
            _HER,
            Method("hebp", "DDPG+HEBP", "hebp"),
            Method("cher", "DDPG+CHER", "cher"),
            Method("dtgsh", "DDPG+DTGSH", "dtgsh"),
        ),
        paper={
            "FetchPush": {
                "ddpg": (0.09, 0.01),
                "her": (1.00, 0.00),
                "hebp": (1.00, 0.00),
                "cher": (1.00, 0.00),
                "dtgsh": (1.00, 0.00),
            },
            "FetchPickAndPlace": {
                "ddpg": (0.04, 0.00),
                "her": (0.89, 0.03),
                "hebp": (0.91, 0.03),
                "cher": (0.91, 0.04),
                "dtgsh": (0.94, 0.01),
            },
            "HandManipulateEggFull": {
                "ddpg": (0.00, 0.00),
                "her": (0.11, 0.01),
                "hebp": (0.14, 0.02),
                "cher": (0.15, 0.01),
                "dtgsh": (0.17, 0.03),
            },
            "HandManipulateBlockRotateXYZ": {
                "ddpg": (0.01, 0.00),
                "her": (0.55, 0.04),
                "hebp": (0.59, 0.02),
                "cher": (0.54, 0.04),
                "dtgsh": (0.62, 0.02),
            },
            "HandManipulatePenRotate": {
                "ddpg": (0.00, 0.00),
                "her": (0.15, 0.02),
                "hebp": (0.20, 0.03),
                "cher": (0.17, 0.03),
                "dtgsh": (0.21, 0.02),
            },
        },
        workers=16,
    ),
    "point-her": Experiment(
        name="point-her",
        title=(
            "HER's claim on the pure-JAX toy tasks: DDPG alone rarely reaches sparse-reward goals, "
            "DDPG+HER does (Andrychowicz et al., 2017); a CPU demonstration, no published figures"
        ),
        tasks=("PointReach", "PointPush"),
        methods=(_DDPG, _HER),
        paper={},
        workers=1,
        epochs=15,
        cycles=10,
        episodes_per_cycle=16,
    ),
    "curriculum-thesis": Experiment(
        name="curriculum-thesis",
        title=(
            "Task-space teachers with DDPG on goal tasks: final success over 1,000 tasks of "
            "the task's own distribution (a thesis on curriculum RL for sparse-reward "
            "robotics, on panda-gym's Reach and Push with task vectors). Run on the Panda "
            "ports (panda-gym's own tasks, whose boxes are the thesis's: goals +-0.15 m, Reach "
            "heights over 0.3 m, Push object starts +-0.15 m, threshold 0.05 m) and on the "
            "Fetch ports, whose boxes have the same sizes. DDPG with OU noise; HER is the "
            "thesis's variant (each failed episode stored again with its final achieved goal)"
        ),
        tasks=("PandaReach", "PandaPush", "FetchReach", "FetchPush"),
        methods=(
            Method("her", "HER", "her", {**_THESIS, "replay.failed_final_copy": True}),
            Method("alp_gmm", "ALP-GMM", "her", {**_THESIS, "train.teacher": "alp_gmm"}),
            Method("riac", "RIAC", "her", {**_THESIS, "train.teacher": "riac"}),
            Method(
                "alp_gmm_her",
                "ALP-GMM + HER",
                "her",
                {**_THESIS, "train.teacher": "alp_gmm", "replay.failed_final_copy": True},
            ),
            Method(
                "riac_her",
                "RIAC + HER",
                "her",
                {**_THESIS, "train.teacher": "riac", "replay.failed_final_copy": True},
            ),
        ),
        # the figures the thesis states as numbers (the others are read off its curves)
        paper={
            task: {"alp_gmm": (0.886, None), "alp_gmm_her": (0.99, None)}
            if task.endswith("Reach")
            else {"her": (0.567, None), "alp_gmm_her": (0.803, None)}
            for task in ("PandaReach", "PandaPush", "FetchReach", "FetchPush")
        },
        workers=1,
        epochs=50,  # Reach: 50 epochs of 50 episodes
        cycles=50,
        episodes_per_cycle=1,
        task_epochs={"PandaPush": 1000, "FetchPush": 1000},  # Push: 1,000 epochs of 50 episodes
        seeds={"PandaReach": 5, "PandaPush": 3, "FetchReach": 5, "FetchPush": 3},
        overrides={"train.n_test_episodes": 1000},
        test_success="final success over 1,000 tasks of the task's own distribution",
        heatmap=100,  # the thesis's maps: 100 x 100 goals a panel
    ),
    "jaco-stitching": Experiment(
        name="jaco-stitching",
        title=(
            "Goal-based Jaco tasks with DDPG+HER, and JacoPickAndPlace solved by chaining the "
            "JacoPick and JacoPlace policies: naive sequential stitching, and transition "
            "policies trained on a proximity predictor's reward (Lee et al., Composing Complex "
            "Skills by Learning Transition Policies, ICLR 2019); the figures are a seed "
            "project's test success with naive stitching. The seed states no training "
            "budget: every skill cell gets the HER paper's 16-worker budget, as in "
            "dtgsh-table1"
        ),
        tasks=("JacoReach", "JacoPick", "JacoPlace", "JacoPickAndPlace"),
        methods=(
            _HER,
            Method(
                "naive",
                "naive stitching",
                "her",
                stitch="naive",
                skills=("JacoPick", "JacoPlace"),
                chain="jaco_pick_and_place",
            ),
            Method(
                "transition",
                "transition policies",
                "her",
                {"train.epochs": 10},  # each round's learner
                stitch="transition",
                skills=("JacoPick", "JacoPlace"),
                chain="jaco_pick_and_place",
                stitch_options={
                    "rounds": 2,
                    "time_limit": 20,
                    "episodes_per_round": 1024,
                    "proximity_steps": 500,
                    "proximity_batch": 1024,
                },
            ),
        ),
        paper={
            "JacoReach": {"her": (0.8, None)},
            "JacoPick": {"her": (0.7, None)},
            "JacoPickAndPlace": {"naive": (0.2, None)},
        },
        workers=16,
        task_methods={
            "JacoReach": ("her",),
            "JacoPick": ("her",),
            "JacoPlace": ("her",),
            "JacoPickAndPlace": ("naive", "transition"),
        },
    ),
    "panda-her": Experiment(
        name="panda-her",
        title=(
            "DDPG+HER on panda-gym 3.0.7's single-arm Franka Panda tasks (Gallouedec et al., "
            "panda-gym: Open-source goal-conditioned environments for robotic learning, 2021), "
            "at the HER paper's 16-worker budget as in dtgsh-table1; panda-gym publishes no "
            "table of final success rates, so the cells stand alone"
        ),
        tasks=(
            "PandaReach",
            "PandaPush",
            "PandaSlide",
            "PandaPickAndPlace",
            "PandaStack",
            "PandaFlip",
        ),
        methods=(_HER,),
        paper={},
        workers=16,
    ),
}
"""The registered experiments."""


def registered() -> tuple[str, ...]:
    """Names accepted by :func:`get`."""
    return tuple(EXPERIMENTS)


def get(name: str) -> Experiment:
    """The experiment registered as ``name``.

    Raises:
      ValueError: for an unknown name, naming the registered ones.
    """
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; allowed: {', '.join(EXPERIMENTS)}")
    return EXPERIMENTS[name]
