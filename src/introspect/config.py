"""The TOML configuration file: a task's labels, its feature spec and the model's settings.

::

    [labels]                  # optional; default the navigation labels
    names = ["approach", "grasp", "lift"]
    start = ["approach"]
    end = ["lift"]
    undesired = []

    [features]                # optional; default the navigation spec
    window = 10
    [[features.field]]
    name = "speed"
    agg = "norm_mean"
    columns = ["vx", "vy"]

    [model]                   # optional; any BehaviourModel parameter
    map_dim = 25
    rho = 40.0
    kappa = 0.1

    [logs]                    # optional
    rate_hz = 5.0

    [bag]                     # optional: how ROS bags are read (see introspect.rosbag)
    odom = "/odom"
    scan = "/scan"
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from .errors import ConfigError
from .features import FeatureSpec
from .labels import NAVIGATION_LABELS, LabelSet

__all__ = ["MODEL_KEYS", "Config", "load_config"]

MODEL_KEYS: dict[str, type | tuple[type, ...]] = {
    "map_dim": int,
    "map_passes": int,
    "map_updates": int,
    "min_angle": (int, float),
    "shuffle_every": int,
    "peak_exponent": (int, float),
    "rate_counts": str,
    "rho": (int, float),
    "split": bool,
    "epsilon": (int, float),
    "emission_floor": (int, float),
    "kappa": (int, float),
    "interpret": str,
    "max_iter": int,
    "tol": (int, float),
    "evidence": str,
    "n_evidence": int,
    "field_levels": int,
    "level_weight": (int, float),
    "item_weight": (int, float),
    "level_prior": (int, float),
    "em_partition_steps": int,
    "em_precision": str,
    "random_state": int,
}
"""Settings of ``[model]`` and their types (the keyword arguments of ``BehaviourModel``)."""


@dataclass(frozen=True)
class Config:
    """A parsed configuration file."""

    label_set: LabelSet = NAVIGATION_LABELS
    feature_spec: FeatureSpec | None = None
    model: dict[str, Any] = field(default_factory=dict)
    rate_hz: float = 5.0
    bag: dict[str, Any] | None = None

    def bag_options(self) -> dict[str, Any]:
        """Keyword arguments of :func:`introspect.rosbag.read_bag` from ``[bag]``."""
        from .rosbag import BagTopics

        table = dict(self.bag or {})
        table.setdefault("rate_hz", self.rate_hz)
        return BagTopics.from_mapping(table, source="[bag]").options()

    def with_label_set(self, label_set: LabelSet) -> Config:
        """The same configuration with another label set (e.g. a loaded model's)."""
        return replace(self, label_set=label_set)


def _check_model(table: dict[str, Any], source: str) -> dict[str, Any]:
    unknown = sorted(set(table) - set(MODEL_KEYS))
    if unknown:
        raise ConfigError(
            f"{source}: unknown [model] keys {unknown}; valid keys are {sorted(MODEL_KEYS)}"
        )
    for key, value in table.items():
        expected = MODEL_KEYS[key]
        wrong_bool = isinstance(value, bool) and expected is not bool
        if wrong_bool or not isinstance(value, expected):
            raise ConfigError(f"{source}: [model] {key} has the wrong type: {value!r}")
    return dict(table)


def load_config(path: str | Path | None) -> Config:
    """Read a configuration file; ``None`` gives the defaults (the navigation task)."""
    if path is None:
        return Config()
    path = Path(path)
    source = str(path)
    try:
        table = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise ConfigError(f"{source}: no such configuration file") from err
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"{source}: cannot read the configuration: {err}") from err
    unknown = sorted(set(table) - {"labels", "features", "model", "logs", "bag"})
    if unknown:
        raise ConfigError(
            f"{source}: unknown sections {unknown}; expected labels, features, model, logs, bag"
        )
    label_set = LabelSet.from_mapping(table["labels"]) if "labels" in table else NAVIGATION_LABELS
    spec = (
        FeatureSpec.from_mapping(table["features"], source=source) if "features" in table else None
    )
    model = _check_model(table.get("model", {}), source)
    logs = table.get("logs", {})
    rate = logs.get("rate_hz", 5.0)
    if not isinstance(rate, int | float) or isinstance(rate, bool) or rate <= 0:
        raise ConfigError(f"{source}: [logs] rate_hz must be a positive number; got {rate!r}")
    bag = table.get("bag")
    if bag is not None:
        from .rosbag import BagTopics

        BagTopics.from_mapping(bag, source=f"{source} [bag]")  # validate now, not at first use
    return Config(label_set=label_set, feature_spec=spec, model=model, rate_hz=float(rate), bag=bag)
