"""Run directories: the resolved plan, metrics (CSV, JSON lines, TensorBoard), checkpoints.

Layout of ``RUN_DIR`` (written by :mod:`jaxher.runner`)::

    config.json      # the Plan (config, env options, seeds, preset), backend, XLA options, versions
    metrics.csv      # one row per epoch and seed: jaxher.train.METRICS, sampler checks, timings
    metrics.jsonl    # one line per epoch: every metric per seed (lists) and their medians
    summary.json     # status, final success, time to the target, compile / first launch /
                     # training seconds of each invocation, gymnasium-robotics scores
    tb/seed-<s>/     # TensorBoard events of seed s; tb/median/: the medians (x-axis env steps)
    checkpoints/<e>/ # orbax checkpoints of the whole state (all seeds), after epoch e
    eval.json        # written by ``jaxher eval``
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import platform
from collections.abc import Mapping, Sequence
from typing import Any

from jaxher.config import Config, DDPGConfig, ReplayConfig, TrainConfig

__all__ = ["RunDir", "config_from_dict", "config_to_dict", "read_json", "versions", "write_json"]

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"
JSONL_FILE = "metrics.jsonl"
SUMMARY_FILE = "summary.json"


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """A JSON-ready dict of ``cfg`` (tuples become lists)."""
    return dataclasses.asdict(cfg)


def _tuplify(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_tuplify(v) for v in value)
    return value


def config_from_dict(d: Mapping[str, Any]) -> Config:
    """Inverse of :func:`config_to_dict`; validates like the dataclasses do.

    Raises:
      ValueError: for an unknown section or key (naming the allowed ones) or a bad value.
    """
    sections = {"ddpg": DDPGConfig, "replay": ReplayConfig, "train": TrainConfig}
    if not isinstance(d, Mapping):
        raise ValueError(f"a config must be a JSON object, got {type(d).__name__}")
    unknown = sorted(set(d) - set(sections))
    if unknown:
        raise ValueError(f"unknown config section(s) {unknown}; allowed: {sorted(sections)}")
    built = {}
    for name, cls in sections.items():
        values = d.get(name, {})
        allowed = [f.name for f in dataclasses.fields(cls)]
        bad = sorted(set(values) - set(allowed))
        if bad:
            raise ValueError(
                f"unknown key(s) {', '.join(f'{name}.{k}' for k in bad)}; allowed: "
                f"{', '.join(f'{name}.{k}' for k in allowed)}"
            )
        built[name] = cls(**{k: _tuplify(v) for k, v in values.items()})
    return Config(**built)


def versions() -> dict[str, str]:
    """Versions of Python and the packages a run's numbers depend on."""
    from importlib import metadata

    out = {"python": platform.python_version()}
    for dist in (
        "jaxher",
        "jax",
        "jaxlib",
        "flax",
        "optax",
        "mujoco",
        "mujoco-mjx",
        "warp-lang",
        "brax",
        "gymnasium-robotics",
        "panda-gym",
        "pybullet",
    ):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    return out


def write_json(path: str, record: Any) -> None:
    """Writes ``record`` to ``path`` as JSON through a temporary file (never half-written)."""
    tmp = f"{path}.{os.getpid()}.tmp"  # processes writing one file each replace it whole
    with open(tmp, "w") as f:
        json.dump(record, f, indent=2, sort_keys=True, default=str)
    os.replace(tmp, path)


def read_json(path: str) -> dict[str, Any] | None:
    """The JSON record at ``path``; None if there is none or it is not valid JSON."""
    if not os.path.isfile(path):
        return None
    try:
        with open(path) as f:
            return json.load(f)
    except json.JSONDecodeError:
        return None


class RunDir:
    """Reads and writes one run directory (see the module docstring)."""

    def __init__(self, path: str | os.PathLike):
        self.path = os.path.abspath(os.fspath(path))

    @property
    def config_path(self) -> str:
        return os.path.join(self.path, CONFIG_FILE)

    @property
    def checkpoint_dir(self) -> str:
        return os.path.join(self.path, "checkpoints")

    @property
    def metrics_path(self) -> str:
        return os.path.join(self.path, METRICS_FILE)

    @property
    def jsonl_path(self) -> str:
        return os.path.join(self.path, JSONL_FILE)

    @property
    def summary_path(self) -> str:
        return os.path.join(self.path, SUMMARY_FILE)

    @property
    def tb_dir(self) -> str:
        return os.path.join(self.path, "tb")

    def exists(self) -> bool:
        """Whether the directory holds a run (its ``config.json``)."""
        return os.path.isfile(self.config_path)

    def check_writable(self) -> None:
        """Raises ValueError, naming the path, when the run directory cannot be made or
        written (checked before anything compiles)."""
        probe = self.path
        while not os.path.exists(probe):
            parent = os.path.dirname(probe)
            if parent == probe:
                break
            probe = parent
        if not os.path.isdir(probe):
            raise ValueError(f"run directory {self.path} cannot be made: {probe} is a file")
        if not os.access(probe, os.W_OK):
            raise ValueError(f"run directory {self.path} cannot be made: {probe} is not writable")

    # -- config --------------------------------------------------------------------------
    def write_config(self, record: Mapping[str, Any]) -> None:
        os.makedirs(self.path, exist_ok=True)
        write_json(self.config_path, dict(record))

    def read_config(self) -> dict[str, Any]:
        """The stored ``config.json`` record.

        Raises:
          FileNotFoundError: when the directory holds no run.
          ValueError: when ``config.json`` is not valid JSON.
        """
        if not self.exists():
            raise FileNotFoundError(f"{self.path} is not a jaxher run directory (no {CONFIG_FILE})")
        try:
            with open(self.config_path) as f:
                return json.load(f)
        except json.JSONDecodeError as err:
            raise ValueError(f"{self.config_path} is not valid JSON ({err})") from None

    # -- metrics -------------------------------------------------------------------------
    def read_metrics(self) -> list[dict[str, str]]:
        """The rows of ``metrics.csv`` (a partial last row, from a crash mid-write, is left out)."""
        if not os.path.isfile(self.metrics_path):
            return []
        with open(self.metrics_path, newline="") as f:
            rows = list(csv.DictReader(f))
        return [r for r in rows if None not in r.values() and None not in r]

    def read_epochs(self) -> list[dict[str, Any]]:
        """The lines of ``metrics.jsonl``, one per epoch (a partial last line is left out)."""
        if not os.path.isfile(self.jsonl_path):
            return []
        out = []
        with open(self.jsonl_path) as f:
            for line in f:
                try:
                    out.append(json.loads(line))
                except json.JSONDecodeError:
                    break  # a line cut short by a crash: what follows is not trusted
        return out

    def truncate_metrics(self, last_epoch: int) -> None:
        """Keeps the rows of epochs up to ``last_epoch`` (the checkpoint resumed from); drops
        later ones and any partial row."""
        rows = [r for r in self.read_metrics() if int(r["epoch"]) <= last_epoch]
        epochs = [e for e in self.read_epochs() if int(e["epoch"]) <= last_epoch]
        for path, keep in ((self.metrics_path, rows), (self.jsonl_path, epochs)):
            if not os.path.isfile(path):
                continue
            if not keep:
                os.remove(path)
                continue
            tmp = path + ".tmp"
            with open(tmp, "w", newline="") as f:
                if path == self.metrics_path:
                    writer = csv.DictWriter(f, fieldnames=list(keep[0]))
                    writer.writeheader()
                    writer.writerows(keep)
                else:
                    f.writelines(json.dumps(e, sort_keys=True) + "\n" for e in keep)
            os.replace(tmp, path)

    def append_epoch(self, rows: Sequence[Mapping[str, Any]], line: Mapping[str, Any]) -> None:
        """One epoch: per-seed ``rows`` into ``metrics.csv``, ``line`` into ``metrics.jsonl``."""
        new = not os.path.isfile(self.metrics_path)
        with open(self.metrics_path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            if new:
                writer.writeheader()
            writer.writerows(rows)
        with open(self.jsonl_path, "a") as f:
            f.write(json.dumps(dict(line), sort_keys=True) + "\n")

    # -- summary -------------------------------------------------------------------------
    def read_summary(self) -> dict[str, Any] | None:
        return read_json(self.summary_path)

    def write_summary(self, summary: Mapping[str, Any]) -> None:
        write_json(self.summary_path, dict(summary))
