"""Run directories: the resolved config, metrics (CSV + TensorBoard) and checkpoints.

Layout of ``RUN_DIR``::

    config.json      # resolved Config, env name and options, seed, backend, versions
    metrics.csv      # one row per epoch (the keys of jaxher.train.METRICS + timings)
    tb/              # TensorBoard event files (tensorboardX)
    checkpoints/     # orbax checkpoints, one directory per epoch
    eval.json        # written by ``jaxher eval``
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import platform
from collections.abc import Mapping
from typing import Any

from jaxher.config import Config, DDPGConfig, ReplayConfig, TrainConfig

__all__ = ["RunDir", "config_from_dict", "config_to_dict"]

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """A JSON-ready dict of ``cfg`` (tuples become lists)."""
    return dataclasses.asdict(cfg)


def _tuplify(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_tuplify(v) for v in value)
    return value


def config_from_dict(d: Mapping[str, Any]) -> Config:
    """Inverse of :func:`config_to_dict`; validates like the dataclasses do."""
    sections = {"ddpg": DDPGConfig, "replay": ReplayConfig, "train": TrainConfig}
    unknown = sorted(set(d) - set(sections))
    if unknown:
        raise ValueError(f"unknown config section(s) {unknown}; allowed: {sorted(sections)}")
    return Config(
        **{
            name: cls(**{k: _tuplify(v) for k, v in d.get(name, {}).items()})
            for name, cls in sections.items()
        }
    )


def _versions() -> dict[str, str]:
    from importlib import metadata

    out = {"python": platform.python_version()}
    for dist in ("jax", "jaxlib", "flax", "optax", "mujoco", "mujoco-mjx", "brax"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    return out


class RunDir:
    """Reads and writes one run directory (see the module docstring)."""

    def __init__(self, path: str | os.PathLike):
        self.path = os.path.abspath(os.fspath(path))

    # -- config ------------------------------------------------------------------------
    @property
    def config_path(self) -> str:
        return os.path.join(self.path, CONFIG_FILE)

    @property
    def checkpoint_dir(self) -> str:
        return os.path.join(self.path, "checkpoints")

    @property
    def metrics_path(self) -> str:
        return os.path.join(self.path, METRICS_FILE)

    def exists(self) -> bool:
        return os.path.isfile(self.config_path)

    def write_config(
        self,
        cfg: Config,
        *,
        seed: int,
        env_options: Mapping[str, Any],
        backend: str,
        xla_options: Mapping[str, Any] | None = None,
    ) -> None:
        os.makedirs(self.path, exist_ok=True)
        record = {
            "config": config_to_dict(cfg),
            "env_options": dict(env_options),
            "seed": int(seed),
            "backend": backend,
            "xla_options": dict(xla_options or {}),
            "versions": _versions(),
        }
        tmp = self.config_path + ".tmp"
        with open(tmp, "w") as f:
            json.dump(record, f, indent=2, sort_keys=True)
        os.replace(tmp, self.config_path)  # atomic: never a half-written config

    def read_config(self) -> tuple[Config, int, dict[str, Any], dict[str, Any]]:
        """Returns ``(cfg, seed, env_options, record)``.

        Raises:
          FileNotFoundError: when ``RUN_DIR/config.json`` is missing.
        """
        if not self.exists():
            raise FileNotFoundError(f"{self.path} is not a jaxher run directory (no {CONFIG_FILE})")
        with open(self.config_path) as f:
            record = json.load(f)
        cfg = config_from_dict(record["config"])
        return cfg, int(record["seed"]), dict(record.get("env_options", {})), record

    # -- metrics -----------------------------------------------------------------------
    def read_metrics(self) -> list[dict[str, str]]:
        if not os.path.isfile(self.metrics_path):
            return []
        with open(self.metrics_path, newline="") as f:
            return list(csv.DictReader(f))

    def truncate_metrics(self, last_epoch: int) -> None:
        """Drops rows of epochs after ``last_epoch`` (written after the last checkpoint)."""
        rows = [r for r in self.read_metrics() if int(r["epoch"]) <= last_epoch]
        if not rows:
            if os.path.isfile(self.metrics_path):
                os.remove(self.metrics_path)
            return
        tmp = self.metrics_path + ".tmp"
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, self.metrics_path)

    def append_metrics(self, row: Mapping[str, Any]) -> None:
        new = not os.path.isfile(self.metrics_path)
        with open(self.metrics_path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(row))
            if new:
                writer.writeheader()
            writer.writerow(row)
