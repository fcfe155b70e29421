"""ROS bags → Trajectories: odometry, laser scans and labels aligned onto the fixed clock.

What lives here: :func:`read_bag` (one bag, a list of bags or a folder of bags → one
:class:`~introspect.trajectories.Trajectories` of the navigation task's raw variables
:data:`BAG_VARIABLES`), :func:`is_bag` and :func:`find_bags` (which paths are bags), the
:class:`BagTopics` value (the ``[bag]`` table of a config file), :func:`write_bag`
(arrays → a new bag, for examples and tests), and the pure alignment kernels
(:func:`wrap_angle`, :func:`yaw_from_quaternion`, :func:`clean_order`, :func:`find_gaps`,
:func:`covered`, :func:`nearest`, :func:`cumulative_path`, :func:`runs_of`), which take
arrays and validate nothing.

Bags are read with ``rosbags`` (no ROS installation): ROS 1 ``.bag`` files, ROS 2 bag
folders (sqlite3 or MCAP storage) and bare ``.mcap`` / ``.db3`` files. The alignment
rules (clocks, time span, the grid, interpolation, nearest-scan attachment, gaps,
labels) are described in ``docs/rosbags.md`` and in :func:`read_bag`. The table built
here goes through :func:`introspect.logs.trajectories_from_frame`, so a bag and a CSV
log are validated by the same code. The laser variables come from
:func:`introspect.scan.summarise_scan` and the laser's health from
:func:`introspect.scan.no_return_share`, as in the simulator. Nothing here learns, prints,
or knows the label names beyond the label set it is given.
"""

from __future__ import annotations

import csv
import itertools
import math
import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from .errors import ConfigError, DataWarning, InputError
from .labels import NAVIGATION_LABELS, NOMARK, LabelSet
from .logs import regular_grid, trajectories_from_frame
from .scan import (
    HEALTH_VARIABLES,
    POSE_VARIABLES,
    SCAN_VARIABLES,
    no_return_share,
    summarise_scan,
)
from .trajectories import Trajectories, Trajectory

__all__ = [
    "ABSOLUTE_TIME",
    "BAG_SUFFIXES",
    "BAG_VARIABLES",
    "CMD_TYPES",
    "CMD_VARIABLES",
    "LABEL_TYPES",
    "ODOM_TYPES",
    "POSE_VARIABLES",
    "SCAN_TYPES",
    "TIME_SOURCES",
    "BagTopics",
    "clean_order",
    "covered",
    "cumulative_path",
    "find_bags",
    "find_gaps",
    "is_bag",
    "nearest",
    "read_bag",
    "runs_of",
    "wrap_angle",
    "write_bag",
    "yaw_from_quaternion",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
StrArray = npt.NDArray[np.str_]
PathLike = str | os.PathLike[str]


BAG_VARIABLES: tuple[str, ...] = (*POSE_VARIABLES, *SCAN_VARIABLES)
"""The 16 raw columns :func:`read_bag` produces, in order (design §2)."""

CMD_VARIABLES: tuple[str, ...] = ("cmd_vx", "cmd_vy", "cmd_omega")
"""The extra raw columns added when a velocity command topic is read."""

BAG_SUFFIXES: tuple[str, ...] = (".bag", ".mcap", ".db3")
"""File suffixes read as bags (a ROS 2 bag is also a folder holding ``metadata.yaml``)."""

ODOM_TYPES: tuple[str, ...] = (
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
)
"""Message types accepted for the odometry topic."""

SCAN_TYPES: tuple[str, ...] = ("sensor_msgs/msg/LaserScan",)
"""Message types accepted for the laser topic."""

CMD_TYPES: tuple[str, ...] = ("geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped")
"""Message types accepted for the velocity command topic."""

LABEL_TYPES: tuple[str, ...] = ("std_msgs/msg/String",)
"""Message types accepted for the observer's label topic."""

TIME_SOURCES: tuple[str, ...] = ("header", "log")
"""``header``: header stamps (log time for a topic without them); ``log``: log time only."""

ABSOLUTE_TIME = 1.0e9
"""Label times at or above this many seconds are Unix-epoch times, not bag-relative ones."""

_MAX_LISTED = 10  # items named one by one in a warning
_GRID_EPS = 1e-6  # fraction of a step: a time this close to a grid sample is on it


# ---------------------------------------------------------------------------------------
# Pure kernels: arrays in, arrays out, no validation.
# ---------------------------------------------------------------------------------------


def wrap_angle(angle: npt.ArrayLike) -> FloatArray:
    """Wrap angles into ``[-π, π)``.

    Parameters
    ----------
    angle : array_like of shape (n,)
        Radians.

    Returns
    -------
    array of shape (n,)
    """
    a = np.asarray(angle, dtype=np.float64)
    out: FloatArray = np.mod(a + math.pi, 2.0 * math.pi) - math.pi
    return out


def yaw_from_quaternion(
    qx: FloatArray, qy: FloatArray, qz: FloatArray, qw: FloatArray
) -> FloatArray:
    """The heading (rotation about z) of unit quaternions, in ``(-π, π]``.

    Parameters
    ----------
    qx, qy, qz, qw : arrays of shape (n,)
        Quaternion components as in ``geometry_msgs/Quaternion``.

    Returns
    -------
    array of shape (n,)
        ``atan2(2 (w z + x y), 1 - 2 (y² + z²))``, the yaw of the ZYX Euler angles.
    """
    out: FloatArray = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return out


def clean_order(t_ns: IntArray) -> IntArray:
    """Indices that sort stamps and drop repeated ones (the first received is kept).

    Parameters
    ----------
    t_ns : array of shape (n,)
        Stamps in integer nanoseconds, in the order the messages were logged.

    Returns
    -------
    array of shape (m,)
        Positions into ``t_ns`` giving strictly increasing stamps; among messages with
        the same stamp, the one logged first.
    """
    order = np.argsort(t_ns, kind="stable")
    ordered = t_ns[order]
    keep = np.ones(order.shape[0], dtype=np.bool_)
    keep[1:] = ordered[1:] != ordered[:-1]
    out: IntArray = order[keep].astype(np.int64)
    return out


def find_gaps(t: FloatArray, tolerance: float) -> IntArray:
    """Positions ``i`` where ``t[i + 1] - t[i]`` exceeds ``tolerance``.

    Parameters
    ----------
    t : array of shape (n,)
        Strictly increasing message times, seconds.
    tolerance : float
        The longest silence accepted, seconds.

    Returns
    -------
    array of shape (n_gaps,)
    """
    out: IntArray = np.flatnonzero(np.diff(t) > tolerance).astype(np.int64)
    return out


def covered(t: FloatArray, grid: FloatArray, tolerance: float) -> BoolArray:
    """Which grid times a topic covers: within its messages and not inside one of its gaps.

    Parameters
    ----------
    t : array of shape (n,)
        Strictly increasing message times, seconds, n >= 1.
    grid : array of shape (m,)
        Grid times, seconds.
    tolerance : float
        Gap tolerance, seconds.

    Returns
    -------
    array of shape (m,) of bool
        True where the grid time equals a message time, or lies between two
        consecutive messages at most ``tolerance`` apart.
    """
    n = t.shape[0]
    inside = (grid >= t[0]) & (grid <= t[-1])
    if n == 1:
        return inside & (grid == t[0])
    left = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, n - 2)
    on_message = (grid == t[left]) | (grid == t[left + 1])
    short = (t[left + 1] - t[left]) <= tolerance
    out: BoolArray = inside & (on_message | short)
    return out


def nearest(t: FloatArray, grid: FloatArray) -> tuple[IntArray, FloatArray]:
    """The message nearest in time to each grid time (the earlier one on a tie).

    Parameters
    ----------
    t : array of shape (n,)
        Strictly increasing message times, n >= 1.
    grid : array of shape (m,)

    Returns
    -------
    index : array of shape (m,)
        Position of the nearest message.
    distance : array of shape (m,)
        ``|t[index] - grid|``, seconds.
    """
    n = t.shape[0]
    after = np.clip(np.searchsorted(t, grid, side="left"), 0, n - 1)
    before = np.clip(after - 1, 0, n - 1)
    d_after = np.abs(t[after] - grid)
    d_before = np.abs(t[before] - grid)
    index = np.where(d_before <= d_after, before, after).astype(np.int64)
    distance: FloatArray = np.minimum(d_before, d_after)
    return index, distance


def cumulative_path(x: FloatArray, y: FloatArray) -> FloatArray:
    """Length of the polyline through the points, from the first point to each.

    Parameters
    ----------
    x, y : arrays of shape (n,)

    Returns
    -------
    array of shape (n,)
        ``s[0] = 0``, ``s[i] = s[i-1] + |p_i - p_{i-1}|``.
    """
    out: FloatArray = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))))
    return out


def runs_of(mask: BoolArray) -> list[tuple[int, int]]:
    """Maximal runs of consecutive ``True`` values as half-open ``(start, stop)`` pairs."""
    padded = np.concatenate(([False], mask, [False])).astype(np.int8)
    edges = np.diff(padded)
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)
    return [(int(a), int(b)) for a, b in zip(starts, stops, strict=True)]


# ---------------------------------------------------------------------------------------
# Values.
# ---------------------------------------------------------------------------------------


def _topic_name(value: Any, key: str, source: str, optional: bool) -> str | None:
    if value is None and optional:
        return None
    if not isinstance(value, str) or not value.strip():
        wanted = "a topic name or none" if optional else "a topic name"
        raise ConfigError(f"{source}: {key} must be {wanted} (e.g. '/odom'); got {value!r}")
    return value


def _positive(value: Any, key: str, source: str, optional: bool = False) -> float | None:
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{source}: {key} must be a positive number; got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{source}: {key} must be a positive number; got {value!r}")
    return float(value)


def _goal(value: Any, source: str) -> tuple[float, float] | None:
    if value is None:
        return None
    if isinstance(value, str):
        parts = value.split(",")
        try:
            value = [float(p) for p in parts]
        except ValueError:
            value = parts
    if (
        not isinstance(value, Sequence)
        or len(value) != 2
        or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in value
        )
    ):
        raise ConfigError(
            f"{source}: goal must be two finite numbers X, Y (metres, in the start frame); "
            f"got {value!r}"
        )
    return (float(value[0]), float(value[1]))


@dataclass(frozen=True)
class BagTopics:
    """Which topics of a bag to read, and how to align them: the ``[bag]`` table.

    ::

        [bag]
        odom = "/odom"            # nav_msgs/Odometry (or geometry_msgs/PoseStamped)
        scan = "/scan"            # sensor_msgs/LaserScan
        cmd = "/cmd_vel"          # optional geometry_msgs/Twist: adds cmd_vx, cmd_vy, cmd_omega
        label_topic = "/observer" # optional std_msgs/String of label marks
        rate_hz = 5.0
        goal = [10.0, 0.5]        # optional, start frame; default the run's final pose
        gap_tolerance = 0.5       # optional, seconds
        scan_tolerance = 0.25     # optional, seconds; default gap_tolerance / 2
        time_source = "header"    # or "log"

    Parameters
    ----------
    odom, scan : str
        The odometry and laser topics (required in every bag).
    cmd, label_topic : str or None
        Optional velocity command and label topics.
    rate_hz : float
        The fixed clock's rate.
    goal : (float, float) or None
        The goal in the start frame, metres; ``None``: the final pose of each run.
    gap_tolerance : float
        The longest silence of the odometry or laser topic accepted, seconds.
    scan_tolerance : float or None
        The farthest a scan may be from a grid sample to be attached to it, seconds;
        ``None``: ``gap_tolerance / 2``.
    time_source : {"header", "log"}
        Which stamps place the messages on the clock (see :func:`read_bag`).
    """

    odom: str = "/odom"
    scan: str = "/scan"
    cmd: str | None = None
    label_topic: str | None = None
    rate_hz: float = 5.0
    goal: tuple[float, float] | None = None
    gap_tolerance: float = 0.5
    scan_tolerance: float | None = None
    time_source: str = "header"
    _source: str = field(default="bag options", repr=False, compare=False)

    def __post_init__(self) -> None:
        source = self._source
        _topic_name(self.odom, "odom", source, optional=False)
        _topic_name(self.scan, "scan", source, optional=False)
        _topic_name(self.cmd, "cmd", source, optional=True)
        _topic_name(self.label_topic, "label_topic", source, optional=True)
        object.__setattr__(self, "rate_hz", _positive(self.rate_hz, "rate_hz", source))
        object.__setattr__(self, "goal", _goal(self.goal, source))
        object.__setattr__(
            self, "gap_tolerance", _positive(self.gap_tolerance, "gap_tolerance", source)
        )
        object.__setattr__(
            self,
            "scan_tolerance",
            _positive(self.scan_tolerance, "scan_tolerance", source, optional=True),
        )
        if self.time_source not in TIME_SOURCES:
            raise ConfigError(
                f"{source}: time_source must be one of {list(TIME_SOURCES)}; "
                f"got {self.time_source!r}"
            )
        topics = [t for t in (self.odom, self.scan, self.cmd, self.label_topic) if t]
        if len(set(topics)) != len(topics):
            raise ConfigError(f"{source}: each role needs its own topic; got {topics}")

    @property
    def scan_window(self) -> float:
        """The scan tolerance in effect, seconds."""
        return self.scan_tolerance if self.scan_tolerance is not None else self.gap_tolerance / 2

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], *, source: str = "[bag]") -> BagTopics:
        """Build from the ``[bag]`` table of a config file.

        Raises
        ------
        ConfigError
            An unknown key or a bad value; the message names ``source`` and the key.
        """
        known = (
            "odom",
            "scan",
            "cmd",
            "label_topic",
            "rate_hz",
            "goal",
            "gap_tolerance",
            "scan_tolerance",
            "time_source",
        )
        extra = sorted(set(table) - set(known))
        if extra:
            raise ConfigError(f"{source}: unknown keys in [bag]: {extra}; expected {list(known)}")
        return cls(**{k: table[k] for k in known if k in table}, _source=source)

    def to_mapping(self) -> dict[str, Any]:
        """The ``[bag]`` table (TOML-ready: keys whose value is ``None`` are left out)."""
        out: dict[str, Any] = {
            "odom": self.odom,
            "scan": self.scan,
            "cmd": self.cmd,
            "label_topic": self.label_topic,
            "rate_hz": self.rate_hz,
            "goal": list(self.goal) if self.goal is not None else None,
            "gap_tolerance": self.gap_tolerance,
            "scan_tolerance": self.scan_tolerance,
            "time_source": self.time_source,
        }
        return {k: v for k, v in out.items() if v is not None}

    def options(self) -> dict[str, Any]:
        """Keyword arguments of :func:`read_bag` (``read_bag(path, **topics.options())``)."""
        return {
            "odom": self.odom,
            "scan": self.scan,
            "cmd": self.cmd,
            "label_topic": self.label_topic,
            "rate_hz": self.rate_hz,
            "goal": self.goal,
            "gap_tolerance": self.gap_tolerance,
            "scan_tolerance": self.scan_tolerance,
            "time_source": self.time_source,
        }


@dataclass(frozen=True)
class _Interval:
    """One row of a label file."""

    line: int
    start: float
    end: float
    label: str
    trajectory: str | None


@dataclass(frozen=True)
class _LabelFile:
    """A parsed label file; times as written (absolute or bag-relative seconds)."""

    path: str
    intervals: tuple[_Interval, ...]
    absolute: bool
    by_trajectory: bool


@dataclass(frozen=True)
class _Stream:
    """One topic's messages after cleaning, on the alignment clock."""

    topic: str
    msgtype: str
    t_ns: IntArray
    values: dict[str, Any]


# ---------------------------------------------------------------------------------------
# Finding bags.
# ---------------------------------------------------------------------------------------


def _is_single_bag(path: Path) -> bool:
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    return path.is_file() and path.suffix.lower() in BAG_SUFFIXES


def find_bags(path: PathLike) -> list[Path]:
    """The bags at ``path``: itself if it is a bag, else the bags directly inside it.

    A bag is a ``.bag`` (ROS 1), ``.mcap`` or ``.db3`` file, or a ROS 2 bag folder
    (a folder holding ``metadata.yaml``). In a folder of bags, entries are taken in
    order of name; hidden entries are skipped; subfolders count only if they are ROS 2
    bag folders.

    Returns
    -------
    list of Path
        Empty if ``path`` is neither a bag nor a folder holding bags.
    """
    root = Path(path)
    if _is_single_bag(root):
        return [root]
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if not p.name.startswith(".") and _is_single_bag(p))


def is_bag(path: PathLike) -> bool:
    """Whether :func:`read_bag` (rather than :func:`introspect.logs.load_logs`) reads ``path``.

    True for a bag file (``.bag``, ``.mcap``, ``.db3``), a ROS 2 bag folder, or a folder
    holding bags and no ``.csv`` / ``.parquet`` log; False otherwise (including paths
    that do not exist).
    """
    root = Path(path)
    if _is_single_bag(root):
        return True
    if not root.is_dir() or not find_bags(root):
        return False
    return not any(
        p.is_file() and p.suffix.lower() in (".csv", ".parquet") and not p.name.startswith(".")
        for p in root.iterdir()
    )


def _bag_id(path: Path) -> str:
    return path.name if path.is_dir() else path.stem


# ---------------------------------------------------------------------------------------
# Reading one bag: the boundary with rosbags.
# ---------------------------------------------------------------------------------------


def _listing(items: Sequence[str]) -> str:
    shown = ", ".join(items[:_MAX_LISTED])
    if len(items) > _MAX_LISTED:
        shown += f", and {len(items) - _MAX_LISTED} more"
    return shown


def _plural(count: int, word: str) -> str:
    return f"{count} {word}" + ("" if count == 1 else "s")


def _topic_listing(topics: Mapping[str, Any]) -> str:
    if not topics:
        return "the bag has no topics"
    return "the bag has " + ", ".join(
        f"{name} ({info.msgtype or 'mixed types'}, {_plural(info.msgcount, 'message')})"
        for name, info in sorted(topics.items())
    )


def _check_topic(
    bag: Path, topics: Mapping[str, Any], topic: str, role: str, option: str, types: Sequence[str]
) -> str:
    """The message type of ``topic``, after checking it exists, has messages and fits."""
    wanted = " or ".join(types)
    if topic not in topics:
        raise InputError(
            f"{bag}: the {role} topic {topic!r} ({wanted}) is not in the bag; "
            f"{_topic_listing(topics)}. Name the right topic with {option}"
        )
    msgtype = topics[topic].msgtype
    if msgtype not in types:
        fitting = [name for name, info in sorted(topics.items()) if info.msgtype in types]
        hint = (
            f"topics of a fitting type: {', '.join(fitting)}"
            if fitting
            else "the bag has no topic of a fitting type"
        )
        raise InputError(
            f"{bag}: the {role} topic {topic!r} has type {msgtype or 'mixed types'!r}; "
            f"expected {wanted} ({hint}). Name the right topic with {option}"
        )
    if topics[topic].msgcount == 0:
        raise InputError(f"{bag}: the {role} topic {topic!r} has no messages")
    return str(msgtype)


def _stamp(msg: Any) -> int:
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _pose_fields(msg: Any, msgtype: str) -> tuple[Any, Any | None]:
    if msgtype == "nav_msgs/msg/Odometry":
        return msg.pose.pose, msg.twist.twist
    if msgtype == "geometry_msgs/msg/PoseWithCovarianceStamped":
        return msg.pose.pose, None
    return msg.pose, None


def _extract(msg: Any, msgtype: str, out: dict[str, list[Any]]) -> None:
    """Append the fields we use of one message to the per-topic lists."""
    if msgtype in ODOM_TYPES:
        pose, twist = _pose_fields(msg, msgtype)
        out["stamp"].append(_stamp(msg))
        p, q = pose.position, pose.orientation
        out["pose"].append((p.x, p.y, q.x, q.y, q.z, q.w))
        if twist is not None:
            out["twist"].append((twist.linear.x, twist.linear.y, twist.angular.z))
    elif msgtype in SCAN_TYPES:
        out["stamp"].append(_stamp(msg))
        out["geometry"].append((msg.angle_min, msg.angle_increment, msg.range_min, msg.range_max))
        out["ranges"].append(np.asarray(msg.ranges, dtype=np.float64))
    elif msgtype in CMD_TYPES:
        twist = msg.twist if msgtype == "geometry_msgs/msg/TwistStamped" else msg
        out["stamp"].append(_stamp(msg) if msgtype == "geometry_msgs/msg/TwistStamped" else 0)
        out["twist"].append((twist.linear.x, twist.linear.y, twist.angular.z))
    else:  # std_msgs/msg/String
        out["stamp"].append(0)
        out["data"].append(str(msg.data))


def _read_messages(
    bag: Path, wanted: Mapping[str, tuple[str, str, Sequence[str]]]
) -> tuple[dict[str, str], dict[str, dict[str, list[Any]]]]:
    """Read the wanted topics of one bag; every rosbags failure becomes an InputError.

    ``wanted`` maps a topic to (role, option, accepted types). Returns the
    message type of each topic and, per topic, lists of log times and message fields.
    """
    typestore = get_typestore(Stores.ROS2_HUMBLE)  # used only by bags without definitions
    current = "(opening the bag)"
    try:
        with AnyReader([bag], default_typestore=typestore) as reader:
            topics = reader.topics
            msgtypes = {
                topic: _check_topic(bag, topics, topic, role, option, types)
                for topic, (role, option, types) in wanted.items()
            }
            fields: dict[str, dict[str, list[Any]]] = {
                topic: {
                    "log": [],
                    "stamp": [],
                    "pose": [],
                    "twist": [],
                    "geometry": [],
                    "ranges": [],
                    "data": [],
                }
                for topic in wanted
            }
            connections = [c for c in reader.connections if c.topic in wanted]
            for connection, log_ns, raw in reader.messages(connections=connections):
                current = f"topic {connection.topic!r} at log time {log_ns} ns"
                msg = reader.deserialize(raw, connection.msgtype)
                out = fields[connection.topic]
                out["log"].append(int(log_ns))
                _extract(msg, msgtypes[connection.topic], out)
    except InputError:
        raise
    except FileNotFoundError as err:
        raise InputError(f"{bag}: no such bag ({err})") from err
    except Exception as err:
        # rosbags and its storage back ends (apsw, struct, lz4, zstd, the MCAP parser)
        # raise many unrelated types for a damaged file: all mean the same to the user.
        raise InputError(
            f"{bag}: cannot read the bag, it looks truncated or corrupt "
            f"({type(err).__name__}: {err}; while reading {current}). Re-record or "
            "repair it (`rosbag reindex` for ROS 1, `ros2 bag reindex` for ROS 2)"
        ) from err
    return msgtypes, fields


# ---------------------------------------------------------------------------------------
# Cleaning: the clock, order, duplicates and invalid messages.
# ---------------------------------------------------------------------------------------


def _clock(fields: dict[str, list[Any]], time_source: str) -> tuple[IntArray, BoolArray, str]:
    """Each message's stamp on the alignment clock, which messages are usable, the clock used."""
    log = np.asarray(fields["log"], dtype=np.int64)
    stamp = np.asarray(fields["stamp"], dtype=np.int64)
    if time_source == "log" or not np.any(stamp != 0):
        return log, np.ones(log.shape[0], dtype=np.bool_), "log"
    return stamp, stamp != 0, "header"


def _clean(
    bag: Path,
    topic: str,
    msgtype: str,
    fields: dict[str, list[Any]],
    time_source: str,
    notes: list[str],
) -> _Stream:
    """Sort, de-duplicate and drop unusable messages of one topic; note what was dropped."""
    t_ns, usable, clock = _clock(fields, time_source)
    n = t_ns.shape[0]
    values: dict[str, Any] = {}
    if msgtype in ODOM_TYPES:
        pose = np.asarray(fields["pose"], dtype=np.float64).reshape(n, 6)
        values["x"], values["y"] = pose[:, 0], pose[:, 1]
        values["yaw"] = yaw_from_quaternion(pose[:, 2], pose[:, 3], pose[:, 4], pose[:, 5])
        finite = np.all(np.isfinite(pose), axis=1)
        if fields["twist"]:
            twist = np.asarray(fields["twist"], dtype=np.float64).reshape(n, 3)
            values["twist"] = twist
            finite &= np.all(np.isfinite(twist), axis=1)
    elif msgtype in SCAN_TYPES:
        geometry = np.asarray(fields["geometry"], dtype=np.float64).reshape(n, 4)
        beams = np.asarray([r.shape[0] for r in fields["ranges"]], dtype=np.int64)
        values["geometry"], values["ranges"] = geometry, fields["ranges"]
        finite = (
            np.all(np.isfinite(geometry), axis=1)
            & (geometry[:, 1] != 0)
            & (geometry[:, 3] > 0)
            & (beams > 0)
        )
    elif msgtype in CMD_TYPES:
        twist = np.asarray(fields["twist"], dtype=np.float64).reshape(n, 3)
        values["twist"] = twist
        finite = np.all(np.isfinite(twist), axis=1)
    else:
        values["data"] = np.asarray(fields["data"], dtype=np.str_).reshape(n)
        finite = np.ones(n, dtype=np.bool_)

    good = np.flatnonzero(usable & finite)
    kept = good[clean_order(t_ns[good])]
    dropped = []
    if n_zero := int(np.count_nonzero(~usable)):
        dropped.append(f"{n_zero} with a zero header stamp")
    if n_bad := int(np.count_nonzero(usable & ~finite)):
        what = "an empty or invalid scan" if msgtype in SCAN_TYPES else "non-finite values"
        dropped.append(f"{n_bad} with {what}")
    if n_dup := good.shape[0] - kept.shape[0]:
        dropped.append(f"{n_dup} repeating an earlier stamp")
    if dropped:
        notes.append(
            f"topic {topic!r} ({clock} stamps): dropped {_plural(n - kept.shape[0], 'message')} "
            f"of {n} ({', '.join(dropped)})"
        )
    if kept.shape[0] == 0:
        raise InputError(
            f"{bag}: topic {topic!r} has no usable message (all {n}: {', '.join(dropped)})"
        )
    picked = {
        key: ([value[i] for i in kept] if isinstance(value, list) else value[kept])
        for key, value in values.items()
    }
    return _Stream(topic, msgtype, t_ns[kept], picked)


# ---------------------------------------------------------------------------------------
# Labels.
# ---------------------------------------------------------------------------------------


def _read_label_file(path: PathLike, label_set: LabelSet) -> _LabelFile:
    """Parse a CSV of label intervals ``t_start,t_end,label[,trajectory]``."""
    source = Path(path)
    try:
        with source.open(encoding="utf-8-sig", newline="") as handle:
            rows = list(enumerate(csv.reader(handle), start=1))
    except FileNotFoundError as err:
        raise InputError(f"{source}: no such label file") from err
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise InputError(f"{source}: cannot read the label file as UTF-8 CSV ({err})") from err
    rows = [(n, r) for n, r in rows if any(c.strip() for c in r) and not r[0].startswith("#")]
    expected = "t_start,t_end,label (and optionally trajectory)"
    if not rows:
        raise InputError(f"{source}: the label file is empty; expected a header {expected}")
    line, header = rows[0]
    names = [c.strip() for c in header]
    required = ("t_start", "t_end", "label")
    if any(c not in names for c in required) or set(names) - {*required, "trajectory"}:
        raise InputError(f"{source}, line {line}: expected the header {expected}; got {header}")
    column = {name: names.index(name) for name in names}
    allowed = label_set.all
    intervals: list[_Interval] = []
    for line, row in rows[1:]:
        if len(row) != len(names):
            raise InputError(
                f"{source}, line {line}: expected {len(names)} fields ({','.join(names)}); "
                f"got {len(row)}: {row}"
            )
        times = []
        for key in ("t_start", "t_end"):
            text = row[column[key]].strip()
            try:
                value = float(text)
            except ValueError:
                value = math.nan
            if not math.isfinite(value):
                raise InputError(
                    f"{source}, line {line}, column {key!r}: expected a finite time in "
                    f"seconds; got {text!r}"
                )
            times.append(value)
        if times[1] <= times[0]:
            raise InputError(
                f"{source}, line {line}: t_end {times[1]!r} is not after t_start "
                f"{times[0]!r}; an interval [t_start, t_end) needs t_end > t_start"
            )
        label = row[column["label"]].strip() or NOMARK
        if label not in allowed:
            raise InputError(
                f"{source}, line {line}, column 'label': {label!r} is not in the label set "
                f"{list(allowed)}; fix the file or declare the label in the [labels] table"
            )
        trajectory = row[column["trajectory"]].strip() if "trajectory" in column else None
        intervals.append(_Interval(line, times[0], times[1], label, trajectory))
    if not intervals:
        raise InputError(f"{source}: the label file has a header but no intervals")
    absolute = [iv.start >= ABSOLUTE_TIME for iv in intervals]
    if any(absolute) and not all(absolute):
        first_abs = next(iv.line for iv, a in zip(intervals, absolute, strict=True) if a)
        first_rel = next(iv.line for iv, a in zip(intervals, absolute, strict=True) if not a)
        raise InputError(
            f"{source}: mixes absolute times (Unix epoch seconds, >= {ABSOLUTE_TIME:.0e}; "
            f"line {first_abs}) with times relative to the bag start (line {first_rel}); "
            "use one kind in a file"
        )
    ordered = sorted(intervals, key=lambda iv: (iv.trajectory or "", iv.start))
    for prev, cur in itertools.pairwise(ordered):
        if prev.trajectory == cur.trajectory and cur.start < prev.end:
            raise InputError(
                f"{source}, line {cur.line}: the interval [{cur.start!r}, {cur.end!r}) "
                f"overlaps the one on line {prev.line} [{prev.start!r}, {prev.end!r}); "
                "intervals must not overlap"
            )
    return _LabelFile(str(source), tuple(intervals), all(absolute), "trajectory" in column)


def _interval_labels(
    file: _LabelFile, bag_id: str, origin_ns: int, grid: FloatArray, notes: list[str]
) -> StrArray:
    """Each grid sample's label from the intervals naming this bag (``nomark`` elsewhere)."""
    out = np.full(grid.shape[0], NOMARK, dtype=object)
    shift = origin_ns / 1e9 if file.absolute else 0.0
    empty = []
    for iv in file.intervals:
        if file.by_trajectory and iv.trajectory != bag_id:
            continue
        inside = (grid >= iv.start - shift - 1e-9) & (grid < iv.end - shift - 1e-9)
        if not inside.any():
            empty.append(f"line {iv.line}")
        out[inside] = iv.label
    if empty:
        notes.append(
            f"{_plural(len(empty), 'interval')} of {file.path} cover no grid sample of the "
            f"bag (outside the time span, or shorter than a step between samples): "
            f"{_listing(empty)}"
        )
    result: StrArray = out.astype(np.str_)
    return result


def _topic_labels(
    stream: _Stream,
    t: FloatArray,
    label_set: LabelSet,
    grid: FloatArray,
    rate_hz: float,
    bag: Path,
) -> tuple[StrArray, list[float]]:
    """Label marks of a String topic: each lands on the first grid sample at or after it."""
    out = np.full(grid.shape[0], NOMARK, dtype=object)
    allowed = label_set.all
    lost: list[float] = []
    for time, text in zip(t, stream.values["data"], strict=True):
        label = str(text).strip() or NOMARK
        if label not in allowed:
            raise InputError(
                f"{bag}: topic {stream.topic!r}, message at t = {time:.3f} s: label "
                f"{label!r} is not in the label set {list(allowed)}; declare it in the "
                "[labels] table"
            )
        if label == NOMARK:
            continue
        k = math.ceil((time - grid[0]) * rate_hz - _GRID_EPS)
        if 0 <= k < grid.shape[0]:
            out[k] = label
        else:
            lost.append(float(time))
    result: StrArray = out.astype(np.str_)
    return result, lost


# ---------------------------------------------------------------------------------------
# Alignment of one bag onto the fixed clock.
# ---------------------------------------------------------------------------------------


def _seconds(t_ns: IntArray, origin_ns: int) -> FloatArray:
    out: FloatArray = (t_ns - origin_ns).astype(np.float64) / 1e9
    return out


def _laser(scans: _Stream, index: IntArray) -> dict[str, FloatArray]:
    """The laser variables and the laser's health of the scans ``index`` (one row per entry)."""
    names = (*SCAN_VARIABLES, *HEALTH_VARIABLES)
    out = {name: np.empty(index.shape[0]) for name in names}
    geometry = scans.values["geometry"]
    ranges = scans.values["ranges"]
    unique, inverse = np.unique(index, return_inverse=True)
    keys = [(tuple(geometry[i]), ranges[i].shape[0]) for i in unique]
    for key in dict.fromkeys(keys):
        members = np.array([j for j, k in enumerate(keys) if k == key], dtype=np.int64)
        (angle_min, increment, range_min, range_max), n_beams = key
        angles = angle_min + increment * np.arange(n_beams, dtype=np.float64)
        block = np.stack([ranges[int(unique[j])] for j in members])
        if increment < 0:  # a clockwise scanner: put the beams in increasing angle
            angles, block = angles[::-1], block[:, ::-1]
        summary = summarise_scan(block, angles, max_range=range_max, min_range=range_min)
        summary["laser_no_return"] = no_return_share(
            block, max_range=range_max, min_range=range_min
        )
        rows = np.isin(inverse, members)
        position = np.searchsorted(members, inverse[rows])
        for name in names:
            out[name][rows] = summary[name][position]
    return out


def _gap_notes(
    stream: _Stream,
    t: FloatArray,
    start: float,
    end: float,
    grid: FloatArray,
    tolerance: float,
) -> list[str]:
    notes = []
    for i in find_gaps(t, tolerance):
        a, b = float(t[i]), float(t[i + 1])
        if b <= start or a >= end:
            continue
        n_lost = int(np.count_nonzero((grid > a) & (grid < b)))
        notes.append(
            f"{stream.topic!r} silent for {b - a:.3f} s from t = {a:.3f} s to {b:.3f} s "
            f"({_plural(n_lost, 'grid sample')} dropped)"
        )
    return notes


def _align(
    bag: Path,
    bag_id: str,
    streams: dict[str, _Stream],
    options: BagTopics,
    labels: _LabelFile | None,
    label_set: LabelSet,
) -> pd.DataFrame:
    """One bag's long-format table on the fixed clock (one or more trajectories)."""
    origin_ns = min(int(s.t_ns[0]) for s in streams.values())
    seconds = {topic: _seconds(s.t_ns, origin_ns) for topic, s in streams.items()}
    start, end = _common_span(bag, streams, options, seconds)
    grid = regular_grid(start, end, float(options.rate_hz))
    keep, scan_index, notes = _kept_samples(streams, options, seconds, grid, start, end)
    pieces = runs_of(keep)
    if not pieces:
        raise InputError(
            f"{bag}: no grid sample between {start:.3f} s and {end:.3f} s has both "
            "odometry and a scan within the tolerances; raise gap_tolerance or "
            "scan_tolerance"
        )
    kept = np.flatnonzero(keep)
    g = grid[kept]
    piece_of = np.repeat(np.arange(len(pieces)), [b - a for a, b in pieces])
    odom = streams[options.odom]
    columns = _motion_columns(odom, seconds[options.odom], g, piece_of)
    columns.update(_goal_columns(options.goal, columns["x"], columns["y"], columns["theta"]))
    columns.update(_laser(streams[options.scan], scan_index[kept]))
    if options.cmd is not None:
        cmd = streams[options.cmd]
        last = np.searchsorted(seconds[options.cmd], g + 1e-9, side="right") - 1
        held = np.where((last >= 0)[:, None], cmd.values["twist"][np.maximum(last, 0)], 0.0)
        for j, name in enumerate(CMD_VARIABLES):
            columns[name] = held[:, j]
    marks = _grid_marks(
        bag, bag_id, streams, seconds, options, labels, label_set, origin_ns, grid, keep, notes
    )
    ids = [bag_id] if len(pieces) == 1 else [f"{bag_id}#{k + 1}" for k in range(len(pieces))]
    frame = pd.DataFrame({"trajectory": np.asarray(ids)[piece_of], "t": g})
    for name, values in columns.items():
        frame[name] = values
    frame["label"] = marks[kept]
    if notes:
        warnings.warn(f"{bag}: " + "; ".join(notes), DataWarning, stacklevel=4)
    return frame


def _common_span(
    bag: Path, streams: dict[str, _Stream], options: BagTopics, seconds: dict[str, FloatArray]
) -> tuple[float, float]:
    """The time span, in seconds since the bag's start, that odometry and laser both cover."""
    t_odom, t_scan = seconds[options.odom], seconds[options.scan]
    start = max(float(t_odom[0]), float(t_scan[0]))
    end = min(float(t_odom[-1]), float(t_scan[-1]))
    if start > end:
        spans = ", ".join(
            f"{topic!r} {float(t[0]):.3f}–{float(t[-1]):.3f} s"
            for topic, t in (
                (streams[options.odom].topic, t_odom),
                (streams[options.scan].topic, t_scan),
            )
        )
        raise InputError(
            f"{bag}: the odometry and laser topics never overlap in time ({spans}, seconds "
            "since the bag start); nothing can be aligned. If one topic is stamped on "
            "another clock (e.g. simulated time), try time_source='log' (--time-source log)"
        )
    return start, end


def _kept_samples(
    streams: dict[str, _Stream],
    options: BagTopics,
    seconds: dict[str, FloatArray],
    grid: FloatArray,
    start: float,
    end: float,
) -> tuple[BoolArray, IntArray, list[str]]:
    """Which grid samples are kept, each one's scan, and notes on what was left out.

    A sample is kept when odometry and laser both cover it (no gap longer than
    ``gap_tolerance``) and a scan lies within ``scan_tolerance`` of it.
    """
    odom, scans = streams[options.odom], streams[options.scan]
    t_odom, t_scan = seconds[options.odom], seconds[options.scan]
    tolerance = float(options.gap_tolerance)
    cov_odom = covered(t_odom, grid, tolerance)
    cov_scan = covered(t_scan, grid, tolerance)
    scan_index, scan_distance = nearest(t_scan, grid)
    attached = scan_distance <= options.scan_window + 1e-9
    gaps = _gap_notes(odom, t_odom, start, end, grid, tolerance)
    gaps += _gap_notes(scans, t_scan, start, end, grid, tolerance)
    notes: list[str] = []
    if gaps:
        notes.append(
            f"{_plural(len(gaps), 'gap')} longer than gap_tolerance = {tolerance:g} s "
            f"(not filled; the run is split there): {_listing(gaps)}"
        )
    unattached = cov_odom & cov_scan & ~attached
    if unattached.any():
        first = float(grid[np.argmax(unattached)])
        notes.append(
            f"{_plural(int(unattached.sum()), 'grid sample')} with no scan within "
            f"scan_tolerance = {options.scan_window:g} s dropped (first at t = {first:.3f} s)"
        )
    return cov_odom & cov_scan & attached, scan_index, notes


def _motion_columns(
    odom: _Stream, t_odom: FloatArray, g: FloatArray, piece_of: IntArray
) -> dict[str, Any]:
    """Pose, velocities and distance travelled on the kept grid times ``g``, start frame.

    The pose is interpolated linearly (the heading unwrapped first) and turned into the
    frame of the first kept sample; the velocities come from the odometry's twist, or
    are differentiated from the poses. ``dist`` is 0 at the start of each piece.
    """
    yaw = np.unwrap(odom.values["yaw"])
    x_w = np.interp(g, t_odom, odom.values["x"])
    y_w = np.interp(g, t_odom, odom.values["y"])
    yaw_g = np.interp(g, t_odom, yaw)
    x0, y0, yaw0 = float(x_w[0]), float(y_w[0]), float(yaw_g[0])
    c, s = math.cos(yaw0), math.sin(yaw0)
    x = c * (x_w - x0) + s * (y_w - y0)
    y = -s * (x_w - x0) + c * (y_w - y0)

    if "twist" in odom.values:
        body = odom.values["twist"]
        heading = yaw - yaw0
        vx_m = np.cos(heading) * body[:, 0] - np.sin(heading) * body[:, 1]
        vy_m = np.sin(heading) * body[:, 0] + np.cos(heading) * body[:, 1]
        omega_m = body[:, 2]
    elif t_odom.shape[0] >= 2:
        xs = c * (odom.values["x"] - x0) + s * (odom.values["y"] - y0)
        ys = -s * (odom.values["x"] - x0) + c * (odom.values["y"] - y0)
        vx_m, vy_m = np.gradient(xs, t_odom), np.gradient(ys, t_odom)
        omega_m = np.gradient(yaw, t_odom)
    else:
        vx_m = vy_m = omega_m = np.zeros(1)

    # distance since the previous sample, from the full-rate path
    path = np.interp(g, t_odom, cumulative_path(odom.values["x"], odom.values["y"]))
    dist = np.concatenate(([0.0], np.diff(path)))
    dist[np.flatnonzero(np.diff(piece_of) != 0) + 1] = 0.0
    return {
        "x": x,
        "y": y,
        "theta": wrap_angle(yaw_g - yaw0),
        "vx": np.interp(g, t_odom, vx_m),
        "vy": np.interp(g, t_odom, vy_m),
        "omega": np.interp(g, t_odom, omega_m),
        "dist": dist,
    }


def _goal_columns(
    goal: tuple[float, float] | None, x: FloatArray, y: FloatArray, theta: FloatArray
) -> dict[str, Any]:
    """Distance and bearing to the goal (default: the last kept position)."""
    gx, gy = goal if goal is not None else (float(x[-1]), float(y[-1]))
    dx, dy = gx - x, gy - y
    return {"goal_dist": np.hypot(dx, dy), "goal_bearing": wrap_angle(np.arctan2(dy, dx) - theta)}


def _grid_marks(
    bag: Path,
    bag_id: str,
    streams: dict[str, _Stream],
    seconds: dict[str, FloatArray],
    options: BagTopics,
    labels: _LabelFile | None,
    label_set: LabelSet,
    origin_ns: int,
    grid: FloatArray,
    keep: BoolArray,
    notes: list[str],
) -> StrArray:
    """The observer's label of every grid sample, from the label file or the label topic.

    Appends to ``notes`` the label marks that no kept sample carries.
    """
    if labels is not None:
        return _interval_labels(labels, bag_id, origin_ns, grid, notes)
    if options.label_topic is None:
        unlabelled: StrArray = np.full(grid.shape[0], NOMARK, dtype=object).astype(np.str_)
        return unlabelled
    topic = options.label_topic
    marks, lost = _topic_labels(
        streams[topic], seconds[topic], label_set, grid, float(options.rate_hz), bag
    )
    in_gap = [f"t = {float(grid[k]):.3f} s" for k in np.flatnonzero((marks != NOMARK) & ~keep)]
    lost_text = [f"t = {tm:.3f} s" for tm in lost] + in_gap
    if lost_text:
        notes.append(
            f"{_plural(len(lost_text), 'label mark')} of {topic!r} fall "
            f"outside the aligned samples (before or after the time span, or in a gap) "
            f"and are lost: {_listing(lost_text)}"
        )
    return marks


def _read_one(
    bag: Path, bag_id: str, options: BagTopics, labels: _LabelFile | None, label_set: LabelSet
) -> pd.DataFrame:
    wanted: dict[str, tuple[str, str, Sequence[str]]] = {
        options.odom: ("odometry", "odom=... (--odom)", ODOM_TYPES),
        options.scan: ("laser", "scan=... (--scan)", SCAN_TYPES),
    }
    if options.cmd is not None:
        wanted[options.cmd] = ("velocity command", "cmd=... (--cmd)", CMD_TYPES)
    if options.label_topic is not None:
        wanted[options.label_topic] = ("label", "label_topic=... (--label-topic)", LABEL_TYPES)
    msgtypes, fields = _read_messages(bag, wanted)
    notes: list[str] = []
    streams = {
        topic: _clean(bag, topic, msgtypes[topic], fields[topic], options.time_source, notes)
        for topic in wanted
    }
    if notes:
        warnings.warn(f"{bag}: " + "; ".join(notes), DataWarning, stacklevel=3)
    return _align(bag, bag_id, streams, options, labels, label_set)


# ---------------------------------------------------------------------------------------
# Public entry point.
# ---------------------------------------------------------------------------------------


def _bag_list(path: PathLike | Sequence[PathLike]) -> tuple[list[Path], str]:
    if isinstance(path, str | os.PathLike):
        root = Path(path)
        if not root.exists():
            raise InputError(
                f"{root}: no such file or folder; expected a bag (.bag, .mcap, .db3, or a "
                "ROS 2 bag folder) or a folder of bags"
            )
        bags = find_bags(root)
        if not bags:
            raise InputError(
                f"{root}: not a bag and not a folder holding bags; expected a .bag, .mcap "
                "or .db3 file, a ROS 2 bag folder (with metadata.yaml), or a folder of them"
            )
        return bags, str(root)
    bags = [Path(p) for p in path]
    if not bags:
        raise InputError("no bags given; expected at least one bag path")
    for bag in bags:
        if not bag.exists():
            raise InputError(f"{bag}: no such bag")
        if not _is_single_bag(bag):
            raise InputError(
                f"{bag}: not a bag; expected a .bag, .mcap or .db3 file or a ROS 2 bag folder"
            )
    return bags, f"{len(bags)} bags"


def _bag_ids(bags: Sequence[Path], trajectory_id: str | Sequence[str] | None) -> list[str]:
    if trajectory_id is None:
        ids = [_bag_id(b) for b in bags]
    elif isinstance(trajectory_id, str):
        if len(bags) != 1:
            raise ConfigError(
                f"trajectory_id is one string but {len(bags)} bags are read; give one id "
                "per bag (a list), or none to use the bag names"
            )
        ids = [trajectory_id]
    else:
        ids = [str(i) for i in trajectory_id]
        if len(ids) != len(bags):
            raise ConfigError(
                f"trajectory_id gives {len(ids)} ids for {len(bags)} bags; give one per bag"
            )
    seen: dict[str, Path] = {}
    for bag, run_id in zip(bags, ids, strict=True):
        if not run_id:
            raise ConfigError(f"{bag}: the trajectory id must not be empty")
        if run_id in seen:
            raise InputError(
                f"{bag} and {seen[run_id]} would both be trajectory {run_id!r}; rename a "
                "bag or pass trajectory_id=[...] with one distinct id per bag"
            )
        seen[run_id] = bag
    return ids


def read_bag(
    path: PathLike | Sequence[PathLike],
    *,
    odom: str = "/odom",
    scan: str = "/scan",
    cmd: str | None = None,
    labels: PathLike | None = None,
    label_topic: str | None = None,
    rate_hz: float = 5.0,
    goal: tuple[float, float] | str | None = None,
    label_set: LabelSet = NAVIGATION_LABELS,
    scan_tolerance: float | None = None,
    gap_tolerance: float = 0.5,
    trajectory_id: str | Sequence[str] | None = None,
    time_source: str = "header",
    min_length: int = 10,
) -> Trajectories:
    """Read ROS bags into runs of the navigation task's raw variables on a fixed clock.

    One bag is one trajectory (split in several where a topic falls silent, see
    *Notes*). The 16 raw columns are :data:`BAG_VARIABLES`, then the laser's health
    ``laser_no_return`` (:func:`introspect.scan.no_return_share`), plus
    :data:`CMD_VARIABLES` when ``cmd`` is given.

    Parameters
    ----------
    path : path-like, or sequence of path-like
        A bag (ROS 1 ``.bag``; ROS 2 bag folder with sqlite3 or MCAP storage; bare
        ``.mcap`` or ``.db3`` file), a folder of bags (see :func:`find_bags`), or a
        list of bags.
    odom : str
        Odometry topic: ``nav_msgs/Odometry``, or ``geometry_msgs/PoseStamped`` /
        ``PoseWithCovarianceStamped`` (velocities are then differentiated from the pose).
    scan : str
        Laser topic, ``sensor_msgs/LaserScan``; the scanner is taken to face forward at
        the robot's centre (no TF lookup).
    cmd : str, optional
        Velocity command topic (``geometry_msgs/Twist`` or ``TwistStamped``): adds
        ``cmd_vx, cmd_vy, cmd_omega``, the latest command at or before each sample
        (0 before the first). Commands never limit the time span and have no gaps.
    labels : path-like, optional
        CSV of label intervals ``t_start,t_end,label`` (optional column
        ``trajectory``: the bag's id, needed when several bags are read). A sample at
        time t gets the label of the interval with ``t_start <= t < t_end``, else
        ``nomark``. Times are seconds since the bag start (see *Notes*), or Unix-epoch
        seconds if every ``t_start`` is at least :data:`ABSOLUTE_TIME`.
    label_topic : str, optional
        ``std_msgs/String`` topic of label marks: each message marks its label (empty
        = nothing) on the first grid sample at or after its log time.
    rate_hz : float
        The fixed clock's rate (default 5 Hz).
    goal : (float, float) or "X,Y", optional
        The goal in the start frame, metres; default the position of the run's last
        aligned sample.
    label_set : LabelSet
        The labels the CSV or topic may hold.
    scan_tolerance : float, optional
        Largest |scan time − sample time| for a scan to be attached to a sample,
        seconds (default ``gap_tolerance / 2``).
    gap_tolerance : float
        Longest silence of the odometry or laser topic accepted, seconds (default 0.5).
    trajectory_id : str or sequence of str, optional
        Run id of the bag (one per bag for several); default the bag's file name
        without suffix (the folder name for a ROS 2 bag folder).
    time_source : {"header", "log"}
        ``"header"`` (default): header stamps; a topic whose stamps are all zero, or
        whose type has no header, uses its log time. ``"log"``: log times only.
    min_length : int
        Runs shorter than this (in samples) are skipped with a DataWarning.

    Returns
    -------
    Trajectories
        At ``rate_hz``; ``t`` is in seconds since the bag start.

    Raises
    ------
    InputError
        A missing, truncated or corrupt bag; a topic that is missing (the message lists
        the bag's topics and types), of the wrong type, or empty; odometry and laser
        that never overlap in time; an unreadable label file (file, line) or an unknown
        label; no sample left to align.
    ConfigError
        A bad option value.

    Warns
    -----
    DataWarning
        Messages dropped (zero header stamp among non-zero ones, non-finite values,
        repeated stamps); gaps longer than ``gap_tolerance`` (topic, time, length);
        samples without a scan; labels that land on no sample; skipped short runs.

    Notes
    -----
    Alignment, for each bag:

    1. Stamps are integer nanoseconds on the chosen clock; each topic's messages are
       sorted by stamp and a repeated stamp is dropped (the first logged is kept).
       With ``time_source="header"``, a topic whose header stamps are all zero uses
       log times; one with only some zero stamps drops those messages (a per-message
       fallback would mix two clocks within a topic).
    2. The bag start (time 0) is the earliest stamp among the topics read. The time
       span is where odometry and laser both have messages: from the later first
       message to the earlier last one. The grid is ``start + k / rate_hz`` over it.
    3. Pose and velocity are interpolated linearly (the heading unwrapped first and
       wrapped back to ``[-π, π)``). x, y, theta are relative to the pose at the first
       aligned sample, rotated into that start frame; vx, vy are in the start frame
       (``Odometry`` twists, given in the robot frame, are rotated by the heading);
       omega is the yaw rate. ``dist`` is the increase of the full-rate cumulative
       path length since the previous sample (0 at a run's first sample).
       ``goal_dist`` and ``goal_bearing`` (the goal's direction relative to the
       heading, in ``[-π, π)``) are relative to ``goal``.
    4. Each sample takes the nearest scan (never interpolated) within
       ``scan_tolerance``; "no return" beams (inf, NaN, below ``range_min``, above
       ``range_max``) read ``range_max``; :func:`~introspect.scan.summarise_scan` gives
       the seven laser variables.
    5. A gap is two consecutive odometry or laser messages more than
       ``gap_tolerance`` apart. Gaps are reported, never filled: the samples inside
       one are dropped and the run is split there into trajectories ``<id>#1``,
       ``<id>#2``, ..., so ``t`` stays regular within each. All pieces share the
       bag's start frame and goal.
    """
    options = BagTopics(
        odom=odom,
        scan=scan,
        cmd=cmd,
        label_topic=label_topic,
        rate_hz=rate_hz,
        goal=_goal(goal, "read_bag"),
        gap_tolerance=gap_tolerance,
        scan_tolerance=scan_tolerance,
        time_source=time_source,
        _source="read_bag",
    )
    if not isinstance(label_set, LabelSet):
        raise ConfigError(f"label_set must be a LabelSet; got {type(label_set).__name__}")
    if labels is not None and label_topic is not None:
        raise ConfigError(
            "give labels either as a CSV of intervals (labels=) or as a topic "
            "(label_topic=), not both"
        )
    if isinstance(min_length, bool) or not isinstance(min_length, int) or min_length < 1:
        raise ConfigError(f"min_length must be an integer >= 1; got {min_length!r}")
    bags, source = _bag_list(path)
    ids = _bag_ids(bags, trajectory_id)
    label_file = _read_label_file(labels, label_set) if labels is not None else None
    if label_file is not None and not label_file.by_trajectory and len(bags) > 1:
        raise InputError(
            f"{label_file.path}: {len(bags)} bags are read but the label file has no "
            f"'trajectory' column saying which bag each interval belongs to (ids: "
            f"{_listing(ids)})"
        )
    if label_file is not None and label_file.by_trajectory:
        unknown = sorted({iv.trajectory or "" for iv in label_file.intervals} - set(ids))
        if unknown:
            warnings.warn(
                f"{label_file.path}: intervals for trajectories {unknown} match no bag read "
                f"(ids: {_listing(ids)}); they are ignored",
                DataWarning,
                stacklevel=2,
            )

    runs: list[Trajectory] = []
    columns: tuple[str, ...] | None = None
    for bag, bag_id in zip(bags, ids, strict=True):
        frame = _read_one(bag, bag_id, options, label_file, label_set)
        longest = int(frame.groupby("trajectory", sort=False).size().max())
        if longest < min_length and len(bags) > 1:
            warnings.warn(
                f"{bag}: skipped; its longest run has {_plural(longest, 'sample')}, fewer "
                f"than min_length = {min_length}",
                DataWarning,
                stacklevel=2,
            )
            continue
        part = trajectories_from_frame(
            frame,
            source=str(bag),
            label_set=label_set,
            rate_hz=float(options.rate_hz),
            min_length=min_length,
        )
        columns = part.columns
        runs.extend(part.runs)
    if columns is None:
        raise InputError(
            f"{source}: every bag is shorter than min_length = {min_length} samples; "
            "nothing is left to learn from"
        )
    return Trajectories(tuple(runs), columns, label_set, float(options.rate_hz))


# ---------------------------------------------------------------------------------------
# Writing a bag from arrays (examples, tests, converting simulated runs).
# ---------------------------------------------------------------------------------------


def _as_float(value: npt.ArrayLike, name: str, shape: tuple[int | None, ...]) -> FloatArray:
    array = np.asarray(value, dtype=np.float64)
    if array.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(array.shape, shape, strict=True)
    ):
        wanted = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
        raise ConfigError(f"write_bag: {name} must have shape {wanted}; got {array.shape}")
    return array


def write_bag(
    path: PathLike,
    *,
    t: npt.ArrayLike,
    pose: npt.ArrayLike,
    velocity: npt.ArrayLike,
    ranges: npt.ArrayLike,
    angles: npt.ArrayLike,
    max_range: float,
    scan_t: npt.ArrayLike | None = None,
    labels: npt.ArrayLike | None = None,
    storage: str = "mcap",
    odom: str = "/odom",
    scan: str = "/scan",
    label_topic: str = "/observer",
    start: float = 1.7e9,
) -> Path:
    """Write odometry, laser scans and label marks as a new bag.

    A path ending in ``.bag`` gives a ROS 1 bag; any other path a ROS 2 bag folder with
    ``storage`` ``"mcap"`` or ``"sqlite3"``. Every message has its header stamp equal to
    its log time. Reading the bag back with :func:`read_bag` at the same rate returns
    the pose and velocity columns given here (``dist`` is then the chord between
    consecutive poses).

    Parameters
    ----------
    path : path-like
        Must not exist.
    t : array_like of shape (n,)
        Odometry times, seconds since the bag start, strictly increasing.
    pose : array_like of shape (n, 3)
        x, y (metres) and heading (radians) in the odometry frame.
    velocity : array_like of shape (n, 3)
        vx, vy in the odometry frame (m/s) and the yaw rate (rad/s); written as an
        ``Odometry`` twist, i.e. rotated into the robot frame.
    ranges : array_like of shape (n_scans, n_beams)
        Laser ranges, metres; ``inf`` for no return.
    angles : array_like of shape (n_beams,)
        Evenly spaced, increasing beam angles, radians, 0 ahead.
    max_range : float
        The scanner's range, metres.
    scan_t : array_like of shape (n_scans,), optional
        Scan times; default ``t``.
    labels : array_like of shape (n,) of str, optional
        A ``std_msgs/String`` mark on ``label_topic`` at each ``t`` whose label is not
        ``nomark``.
    storage : {"mcap", "sqlite3"}
        ROS 2 storage plugin (ignored for ``.bag``).
    odom, scan, label_topic : str
        Topic names.
    start : float
        Unix time of ``t = 0``, seconds.

    Returns
    -------
    Path
        The bag written.

    Raises
    ------
    ConfigError
        Arrays of the wrong shape, uneven beam angles, an unknown storage, or an
        existing ``path``.
    """
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    target = Path(path)
    if target.exists():
        raise ConfigError(f"{target}: exists already; write_bag only writes new bags")
    times = _as_float(t, "t", (None,))
    n = times.shape[0]
    poses = _as_float(pose, "pose", (n, 3))
    vel = _as_float(velocity, "velocity", (n, 3))
    beams = _as_float(angles, "angles", (None,))
    scans = _as_float(ranges, "ranges", (None, beams.shape[0]))
    scan_times = times if scan_t is None else _as_float(scan_t, "scan_t", (scans.shape[0],))
    if scan_t is None and scans.shape[0] != n:
        raise ConfigError(
            f"write_bag: ranges has {scans.shape[0]} scans for {n} times; pass scan_t"
        )
    increment = float(beams[-1] - beams[0]) / max(beams.shape[0] - 1, 1)
    if beams.shape[0] < 2 or not np.allclose(np.diff(beams), increment, atol=1e-9):
        raise ConfigError("write_bag: angles must be at least two evenly spaced beam angles")
    marks = None if labels is None else np.asarray(labels, dtype=np.str_).reshape(n)
    ros1 = target.suffix.lower() == ".bag"
    if not ros1 and storage not in ("mcap", "sqlite3"):
        raise ConfigError(f"write_bag: storage must be 'mcap' or 'sqlite3'; got {storage!r}")
    typestore = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    types = typestore.types
    serialize = typestore.serialize_ros1 if ros1 else typestore.serialize_cdr
    base_ns = round(start * 1e9)

    def stamp(seconds: float) -> tuple[int, Any]:
        ns = base_ns + round(seconds * 1e9)
        return ns, types["builtin_interfaces/msg/Time"](
            sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000
        )

    def header(time: Any, frame: str) -> Any:
        extra = {"seq": 0} if ros1 else {}
        return types["std_msgs/msg/Header"](stamp=time, frame_id=frame, **extra)

    vector, point = types["geometry_msgs/msg/Vector3"], types["geometry_msgs/msg/Point"]
    quaternion, twist = types["geometry_msgs/msg/Quaternion"], types["geometry_msgs/msg/Twist"]
    pose_type = types["geometry_msgs/msg/Pose"]
    odometry = types["nav_msgs/msg/Odometry"]
    laser = types["sensor_msgs/msg/LaserScan"]
    string = types["std_msgs/msg/String"]
    covariance = np.zeros(36)
    records: list[tuple[int, int, str, Any]] = []  # (log ns, order, topic, message)
    for i in range(n):
        ns, time = stamp(float(times[i]))
        x, y, heading = (float(v) for v in poses[i])
        c, s = math.cos(heading), math.sin(heading)
        vx, vy, omega = (float(v) for v in vel[i])
        body = (c * vx + s * vy, -s * vx + c * vy)
        msg = odometry(
            header=header(time, "odom"),
            child_frame_id="base_link",
            pose=types["geometry_msgs/msg/PoseWithCovariance"](
                pose=pose_type(
                    position=point(x=x, y=y, z=0.0),
                    orientation=quaternion(
                        x=0.0, y=0.0, z=math.sin(heading / 2), w=math.cos(heading / 2)
                    ),
                ),
                covariance=covariance,
            ),
            twist=types["geometry_msgs/msg/TwistWithCovariance"](
                twist=twist(
                    linear=vector(x=body[0], y=body[1], z=0.0),
                    angular=vector(x=0.0, y=0.0, z=omega),
                ),
                covariance=covariance,
            ),
        )
        records.append((ns, 0, odom, msg))
        if marks is not None and marks[i] != NOMARK and marks[i] != "":
            records.append((ns, 2, label_topic, string(data=str(marks[i]))))
    for i in range(scans.shape[0]):
        ns, time = stamp(float(scan_times[i]))
        msg = laser(
            header=header(time, "laser"),
            angle_min=float(beams[0]),
            angle_max=float(beams[-1]),
            angle_increment=increment,
            time_increment=0.0,
            scan_time=0.0,
            range_min=0.0,
            range_max=float(max_range),
            ranges=scans[i].astype(np.float32),
            intensities=np.zeros(0, dtype=np.float32),
        )
        records.append((ns, 1, scan, msg))
    records.sort(key=lambda r: (r[0], r[1]))
    msgtypes = {
        odom: "nav_msgs/msg/Odometry",
        scan: "sensor_msgs/msg/LaserScan",
        label_topic: "std_msgs/msg/String",
    }
    writer: Any
    if ros1:
        writer = Writer1(target)
    else:
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(target, version=9, storage_plugin=plugin)
    with writer:
        connections: dict[str, Any] = {}
        for ns, _, topic, msg in records:
            if topic not in connections:
                connections[topic] = writer.add_connection(
                    topic, msgtypes[topic], typestore=typestore
                )
            writer.write(connections[topic], ns, serialize(msg, msgtypes[topic]))
    return target
