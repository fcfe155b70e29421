"""The observer's label set L ∪ {nomark}: which labels exist, which are visible, which undesired.

A task declares its labels; nothing else in the library knows their names, except that
the supplementary start and end states attach to the labels declared ``start`` and
``end`` (the paper's visible ``starting`` and ``finishing``). The navigation task's set
is :data:`NAVIGATION_LABELS`; another task declares its own in a TOML config::

    [labels]
    names = ["approach", "grasp", "lift", "drop"]
    start = ["approach"]
    end = ["lift"]
    undesired = ["drop"]
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from .errors import ConfigError

__all__ = ["NAVIGATION_LABELS", "NOMARK", "LabelSet"]

NOMARK = "nomark"
"""The label of a sample the observer did not mark."""


@dataclass(frozen=True)
class LabelSet:
    """The observer's labels and their roles.

    Parameters
    ----------
    names : tuple of str
        The labels L, without ``nomark`` (it is always added as the last label).
    start : tuple of str
        Labels whose substates the supplementary start state leads into (visible starts).
    end : tuple of str
        Labels whose substates lead into the supplementary end state (visible ends).
    undesired : tuple of str
        Failure labels, watched by the monitor.
    """

    names: tuple[str, ...]
    start: tuple[str, ...] = ()
    end: tuple[str, ...] = ()
    undesired: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.names:
            raise ConfigError("a label set needs at least one label; got none")
        if len(set(self.names)) != len(self.names):
            raise ConfigError(f"label names must be unique; got {list(self.names)}")
        if NOMARK in self.names:
            raise ConfigError(f"'{NOMARK}' is implicit and must not be listed among the labels")
        for role in ("start", "end", "undesired"):
            unknown = [n for n in getattr(self, role) if n not in self.names]
            if unknown:
                raise ConfigError(
                    f"labels.{role} names {unknown}, which are not in labels.names "
                    f"{list(self.names)}"
                )

    @property
    def all(self) -> tuple[str, ...]:
        """L ∪ {nomark}, with ``nomark`` last; the order used by every label index."""
        return (*self.names, NOMARK)

    def index(self, label: str) -> int:
        """Position of ``label`` in :attr:`all`."""
        return self.all.index(label)

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any]) -> LabelSet:
        """Build from the ``[labels]`` table of a config file."""
        known = {"names", "start", "end", "undesired"}
        extra = set(table) - known
        if extra:
            raise ConfigError(
                f"unknown keys in [labels]: {sorted(extra)}; expected {sorted(known)}"
            )
        if "names" not in table:
            raise ConfigError("[labels] needs 'names', the list of the observer's labels")

        def strings(key: str) -> tuple[str, ...]:
            value = table.get(key, ())
            if not isinstance(value, Sequence) or isinstance(value, str):
                raise ConfigError(f"labels.{key} must be a list of strings; got {value!r}")
            if not all(isinstance(v, str) for v in value):
                raise ConfigError(f"labels.{key} must be a list of strings; got {value!r}")
            return tuple(value)

        return cls(strings("names"), strings("start"), strings("end"), strings("undesired"))

    def to_mapping(self) -> dict[str, list[str]]:
        """The ``[labels]`` table (JSON/TOML-ready)."""
        return {
            "names": list(self.names),
            "start": list(self.start),
            "end": list(self.end),
            "undesired": list(self.undesired),
        }


NAVIGATION_LABELS = LabelSet(
    names=(
        "starting",
        "progress",
        "obstacle_avoidance",
        "hesitation",
        "search",
        "finishing",
        "collision",
        "stuck",
    ),
    start=("starting",),
    end=("finishing",),
    undesired=("collision", "stuck"),
)
"""The navigation task's labels (design §2): visible, subjective and failure labels."""
