"""Tests of introspect.rosbag: bags of all three formats, written with rosbags' own writers.

The reference run: odometry at 20 Hz (stamps 0.00 + 0.05 j s) on a known piecewise
trajectory, and scans at 10 Hz (0.02 + 0.1 i s) of a known room. The motion changes only
at odometry stamps, so linear interpolation between messages is exact and every
expected value below is computed from the analytic motion, not from the reader:

* 0–6 s: straight ahead at 0.5 m/s (body frame), from heading 2.9 rad;
* 6–12 s: spinning on the spot at 1 rad/s, so the recorded heading crosses ±π
  (at 6.24 s) between two messages, with a grid sample (6.22 s) in between;
* 12–15 s: moving at (0.4, 0.1) m/s in the body frame.

Each scan ``i`` holds 181 beams over the front half-plane: 3 m everywhere, 2.5 m at
+60°, ``0.5 + 0.01 i`` m straight ahead (so the scan attached to a sample can be told
from its ``laser_front``), and four "no return" beams on the far right (inf, NaN, below
``range_min``, above ``range_max``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from introspect.errors import ConfigError, DataWarning, InputError
from introspect.labels import NOMARK
from introspect.rosbag import (
    BAG_VARIABLES,
    CMD_VARIABLES,
    POSE_VARIABLES,
    BagTopics,
    covered,
    find_bags,
    is_bag,
    nearest,
    read_bag,
    wrap_angle,
)
from introspect.rosbag import write_bag as write_bag_from_arrays
from introspect.scan import HEALTH_VARIABLES

EPOCH = 1_700_000_000  # seconds: the bags' clock starts here
NS = 1_000_000_000
YAW0 = 2.9
START = np.array([2.0, -1.0])
N_ODOM = 300  # 0.00 .. 14.95 s
N_SCAN = 149  # 0.02 .. 14.82 s
N_BEAMS = 181
RANGE_MIN, RANGE_MAX = 0.05, 10.0
FORMATS = ("ros1", "sqlite3", "mcap")
TYPESTORES = {
    "ros1": get_typestore(Stores.ROS1_NOETIC),
    "ros2": get_typestore(Stores.ROS2_HUMBLE),
}


# ---------------------------------------------------------------------- the known run


def body_twist(t: float) -> tuple[float, float, float]:
    if t < 6.0:
        return (0.5, 0.0, 0.0)
    if t < 12.0:
        return (0.0, 0.0, 1.0)
    return (0.4, 0.1, 0.0)


def true_yaw(t: float) -> float:
    """Unwrapped heading in the world (odometry) frame."""
    return YAW0 + min(max(t - 6.0, 0.0), 6.0)


def true_position(t: float) -> np.ndarray:
    """World position: straight, spin on the spot, then a straight holonomic move."""
    heading = np.array([math.cos(YAW0), math.sin(YAW0)])
    p = START + 0.5 * min(t, 6.0) * heading
    if t > 12.0:
        c, s = math.cos(YAW0 + 6.0), math.sin(YAW0 + 6.0)
        p = p + (t - 12.0) * np.array([c * 0.4 - s * 0.1, s * 0.4 + c * 0.1])
    return p


def path_length(t: float) -> float:
    return 0.5 * min(t, 6.0) + math.hypot(0.4, 0.1) * max(t - 12.0, 0.0)


ODOM_T = [0.05 * j for j in range(N_ODOM)]
SCAN_T = [0.02 + 0.1 * i for i in range(N_SCAN)]
GRID = np.array([0.02 + 0.2 * k for k in range(75)])  # 0.02 .. 14.82 s


def scan_ranges(i: int) -> np.ndarray:
    r = np.full(N_BEAMS, 3.0)
    r[90] = 0.5 + 0.01 * i  # straight ahead
    r[150] = 2.5  # +60°
    r[0:4] = [np.inf, np.nan, 0.01, 50.0]  # no return: all read RANGE_MAX
    return r.astype(np.float32)


# ---------------------------------------------------------------------- writing bags


def to_ns(t: float) -> int:
    """Seconds since EPOCH as integer nanoseconds since the Unix epoch (no float rounding)."""
    return EPOCH * NS + round(t * NS)


@dataclass
class Message:
    topic: str
    msgtype: str
    log: float  # seconds since EPOCH
    build: Callable[[Any], Any]  # typestore -> message


def _time(ts: Any, t: float | None) -> Any:
    ns = 0 if t is None else to_ns(t)
    return ts.types["builtin_interfaces/msg/Time"](sec=ns // NS, nanosec=ns % NS)


def _header(ts: Any, t: float | None) -> Any:
    header = ts.types["std_msgs/msg/Header"]
    extra = {"seq": 0} if "seq" in header.__dataclass_fields__ else {}
    return header(stamp=_time(ts, t), frame_id="odom", **extra)


def _pose(ts: Any, x: float, y: float, yaw: float) -> Any:
    T = ts.types
    q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
    return T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0), orientation=q
    )


def _twist(ts: Any, vx: float, vy: float, omega: float) -> Any:
    T = ts.types
    v = T["geometry_msgs/msg/Vector3"]
    return T["geometry_msgs/msg/Twist"](
        linear=v(x=vx, y=vy, z=0.0), angular=v(x=0.0, y=0.0, z=omega)
    )


def odom_message(t: float, *, stamp: float | None = None, log: float | None = None) -> Message:
    """Odometry of the known run at time ``t`` (header ``stamp``, default ``t``)."""
    p, yaw, twist = true_position(t), true_yaw(t), body_twist(t)
    stamp = t if stamp is None else stamp

    def build(ts: Any) -> Any:
        T = ts.types
        return T["nav_msgs/msg/Odometry"](
            header=_header(ts, stamp if stamp >= 0 else None),
            child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=_pose(ts, float(p[0]), float(p[1]), math.remainder(yaw, 2 * math.pi)),
                covariance=np.zeros(36),
            ),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=_twist(ts, *twist), covariance=np.zeros(36)
            ),
        )

    return Message("/odom", "nav_msgs/msg/Odometry", t if log is None else log, build)


def pose_message(t: float) -> Message:
    p, yaw = true_position(t), true_yaw(t)

    def build(ts: Any) -> Any:
        return ts.types["geometry_msgs/msg/PoseStamped"](
            header=_header(ts, t), pose=_pose(ts, float(p[0]), float(p[1]), yaw)
        )

    return Message("/pose", "geometry_msgs/msg/PoseStamped", t, build)


def scan_message(i: int, *, stamp: float | None = None, topic: str = "/scan") -> Message:
    t = SCAN_T[i] if stamp is None else stamp

    def build(ts: Any) -> Any:
        return ts.types["sensor_msgs/msg/LaserScan"](
            header=_header(ts, t),
            angle_min=-math.pi / 2,
            angle_max=math.pi / 2,
            angle_increment=math.pi / 180,
            time_increment=0.0,
            scan_time=0.1,
            range_min=RANGE_MIN,
            range_max=RANGE_MAX,
            ranges=scan_ranges(i),
            intensities=np.zeros(0, dtype=np.float32),
        )

    return Message(topic, "sensor_msgs/msg/LaserScan", t, build)


def string_message(t: float, text: str, topic: str = "/observer") -> Message:
    return Message(
        topic, "std_msgs/msg/String", t, lambda ts: ts.types["std_msgs/msg/String"](data=text)
    )


def twist_message(t: float, vx: float, omega: float) -> Message:
    return Message("/cmd_vel", "geometry_msgs/msg/Twist", t, lambda ts: _twist(ts, vx, 0.0, omega))


def reference_messages(
    odom_skip: Sequence[int] = (), scan_skip: Sequence[int] = (20, 40)
) -> list[Message]:
    """The known run; scans 20 and 40 are missing and 21, 39 are late/early."""
    messages = [odom_message(t) for j, t in enumerate(ODOM_T) if j not in odom_skip]
    jitter = {21: -0.01, 39: 0.015}
    messages += [
        scan_message(i, stamp=SCAN_T[i] + jitter.get(i, 0.0))
        for i in range(N_SCAN)
        if i not in scan_skip
    ]
    return messages


def write_bag(path: Path, fmt: str, messages: Sequence[Message]) -> Path:
    """Write ``messages`` (in log-time order) as a ROS 1 bag, or a ROS 2 sqlite3/MCAP bag."""
    ts = TYPESTORES["ros1" if fmt == "ros1" else "ros2"]
    if fmt == "ros1":
        path = path.with_suffix(".bag")
        writer: Any = Writer1(path)
    else:
        plugin = StoragePlugin.SQLITE3 if fmt == "sqlite3" else StoragePlugin.MCAP
        writer = Writer2(path, version=9, storage_plugin=plugin)
    serialize = ts.serialize_ros1 if fmt == "ros1" else ts.serialize_cdr
    with writer:
        connections: dict[tuple[str, str], Any] = {}
        for m in sorted(messages, key=lambda m: m.log):
            key = (m.topic, m.msgtype)
            if key not in connections:
                connections[key] = writer.add_connection(m.topic, m.msgtype, typestore=ts)
            data = serialize(m.build(ts), m.msgtype)
            writer.write(connections[key], to_ns(m.log), data)
    return path


@pytest.fixture(params=FORMATS)
def fmt(request: pytest.FixtureRequest) -> str:
    return str(request.param)


# ---------------------------------------------------------------------- expected table


def expected_table(grid: np.ndarray, scans: list[tuple[float, int]]) -> dict[str, np.ndarray]:
    """Hand-computed raw variables on ``grid`` (start frame at the first sample)."""
    p0, yaw0 = true_position(grid[0]), true_yaw(grid[0])
    c, s = math.cos(yaw0), math.sin(yaw0)
    rot = np.array([[c, s], [-s, c]])  # world -> start frame
    rel = np.array([rot @ (true_position(t) - p0) for t in grid])
    theta = np.array([math.remainder(true_yaw(t) - yaw0, 2 * math.pi) for t in grid])
    vel = []
    for t in grid:
        vx, vy, _ = body_twist(t)
        h = true_yaw(t) - yaw0
        vel.append((math.cos(h) * vx - math.sin(h) * vy, math.sin(h) * vx + math.cos(h) * vy))
    vel_a = np.array(vel)
    s_path = np.array([path_length(t) for t in grid])
    goal = rel[-1]
    d = goal - rel
    # Nearest scan by brute force over every scan of the bag.
    front = []
    for t in grid:
        i = min(scans, key=lambda item: abs(item[0] - t))[1]
        front.append(float(np.float32(0.5 + 0.01 * i)))
    front_a = np.array(front)
    others = 175 * 3.0 + 2.5 + 4 * RANGE_MAX
    return {
        "x": rel[:, 0],
        "y": rel[:, 1],
        "theta": theta,
        "vx": vel_a[:, 0],
        "vy": vel_a[:, 1],
        "omega": np.array([body_twist(t)[2] for t in grid]),
        "dist": np.concatenate(([0.0], np.diff(s_path))),
        "goal_dist": np.hypot(d[:, 0], d[:, 1]),
        "goal_bearing": np.array(
            [
                math.remainder(math.atan2(dy, dx) - th, 2 * math.pi)
                for (dx, dy), th in zip(d, theta, strict=True)
            ]
        ),
        "laser_min": front_a,
        "laser_front": front_a,
        "laser_left": np.full(grid.shape, 2.5),
        "laser_right": np.full(grid.shape, 3.0),
        "laser_mean": (others + front_a) / N_BEAMS,
        "obstacles_near": (front_a < 1.0).astype(float),
        "gaps": np.full(grid.shape, 2.0),
        # the four beams of every scan that return nothing (inf, NaN, too short, too far)
        "laser_no_return": np.full(grid.shape, 4 / N_BEAMS),
    }


def reference_scans(scan_skip: Sequence[int] = (20, 40)) -> list[tuple[float, int]]:
    jitter = {21: -0.01, 39: 0.015}
    return [(SCAN_T[i] + jitter.get(i, 0.0), i) for i in range(N_SCAN) if i not in scan_skip]


def assert_table(run: Any, columns: Sequence[str], expected: dict[str, np.ndarray]) -> None:
    for name in (*BAG_VARIABLES, *HEALTH_VARIABLES):
        got = run.raw[:, list(columns).index(name)]
        np.testing.assert_allclose(got, expected[name], rtol=0, atol=1e-6, err_msg=name)


# ---------------------------------------------------------------------- the aligned table


def test_reference_bag_matches_the_hand_computed_table(tmp_path: Path, fmt: str) -> None:
    bag = write_bag(tmp_path / "run", fmt, reference_messages())
    runs = read_bag(bag)
    assert runs.columns == (*BAG_VARIABLES, *HEALTH_VARIABLES)
    assert runs.ids == ("run",)
    assert runs.rate_hz == 5.0
    run = runs["run"]
    np.testing.assert_allclose(run.t, GRID, atol=1e-9)
    assert_table(run, runs.columns, expected_table(GRID, reference_scans()))
    assert set(run.labels) == {NOMARK}


def test_heading_is_unwrapped_across_pi_then_wrapped_back(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "run", "mcap", reference_messages())
    run = read_bag(bag)[0]
    theta = run.raw[:, BAG_VARIABLES.index("theta")]
    k = int(np.argmin(np.abs(run.t - 6.22)))  # between the messages at 6.20 and 6.25 s
    assert math.remainder(YAW0 + 0.20, 2 * math.pi) > 0 > math.remainder(YAW0 + 0.25, 2 * math.pi)
    assert theta[k] == pytest.approx(0.22, abs=1e-9)  # naive interpolation gives ≈ -2.9
    assert np.all(theta >= -math.pi)
    assert np.all(theta < math.pi)
    # relative heading 6.0 rad at the end of the spin reads 6 - 2π
    assert theta[-1] == pytest.approx(6.0 - 2 * math.pi, abs=1e-9)


def test_nearest_scan_is_attached_never_interpolated(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "run", "sqlite3", reference_messages())
    run = read_bag(bag)[0]
    front = run.raw[:, BAG_VARIABLES.index("laser_front")]
    index = np.rint((front - 0.5) / 0.01).astype(int)  # which scan each sample took
    at = {round(float(t), 2): int(i) for t, i in zip(run.t, index, strict=True)}
    assert at[0.02] == 0
    assert at[1.02] == 10
    assert at[2.02] == 21  # scan 20 is missing; 21 (at 2.11 s) is nearer than 19 (1.92 s)
    assert at[4.02] == 39  # scan 40 is missing; 39 (at 3.935 s) is nearer than 41 (4.12 s)
    np.testing.assert_allclose(front, np.float32(0.5 + 0.01 * index), atol=1e-7)


def test_no_return_beams_read_range_max(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "run", "ros1", reference_messages())
    run = read_bag(bag)[0]
    mean = run.raw[:, BAG_VARIABLES.index("laser_mean")]
    front = run.raw[:, BAG_VARIABLES.index("laser_front")]
    # 175 beams at 3 m, one at 2.5 m, the front beam, and 4 no-return beams at 10 m
    np.testing.assert_allclose(mean, (175 * 3.0 + 2.5 + front + 40.0) / 181, atol=1e-9)
    laser_min = run.raw[:, BAG_VARIABLES.index("laser_min")]
    assert laser_min.min() == pytest.approx(0.5)  # the 0.01 m beam is no return


def test_header_stamps_are_used_over_log_time(tmp_path: Path) -> None:
    messages = reference_messages()
    late = [
        Message(m.topic, m.msgtype, m.log + 0.007, m.build) for m in messages
    ]  # 7 ms of logging latency
    run = read_bag(write_bag(tmp_path / "late", "mcap", late))[0]
    np.testing.assert_allclose(run.t, GRID, atol=1e-9)
    assert_table(run, (*BAG_VARIABLES, *HEALTH_VARIABLES), expected_table(GRID, reference_scans()))
    # with log times the grid moves with them; the bag start moves equally
    log_run = read_bag(write_bag(tmp_path / "late2", "mcap", late), time_source="log")[0]
    np.testing.assert_allclose(log_run.t, GRID, atol=1e-9)


def test_zero_header_stamps_fall_back_to_log_time(tmp_path: Path) -> None:
    messages = [odom_message(t, stamp=-1.0) for t in ODOM_T]  # header stamp 0
    messages += reference_messages()[N_ODOM:]
    run = read_bag(write_bag(tmp_path / "zero", "sqlite3", messages))[0]
    np.testing.assert_allclose(run.t, GRID, atol=1e-9)
    assert_table(run, (*BAG_VARIABLES, *HEALTH_VARIABLES), expected_table(GRID, reference_scans()))


def test_out_of_order_and_repeated_stamps_are_sorted_and_dropped(tmp_path: Path) -> None:
    messages = reference_messages()
    # Messages 50 and 51 logged in swapped order; message 70 logged twice.
    messages[50] = odom_message(ODOM_T[51], log=ODOM_T[50])
    messages[51] = odom_message(ODOM_T[50], log=ODOM_T[51])
    messages.append(odom_message(ODOM_T[70], log=ODOM_T[70] + 0.001))
    bag = write_bag(tmp_path / "messy", "ros1", messages)
    with pytest.warns(DataWarning, match=r"'/odom'.*dropped 1 message of 301.*repeating"):
        run = read_bag(bag)[0]
    assert_table(run, (*BAG_VARIABLES, *HEALTH_VARIABLES), expected_table(GRID, reference_scans()))


def test_a_gap_splits_the_run_and_is_reported(tmp_path: Path) -> None:
    skip = range(101, 120)  # odometry silent from 5.00 to 6.00 s
    bag = write_bag(tmp_path / "gap", "mcap", reference_messages(odom_skip=skip))
    with pytest.warns(
        DataWarning, match=r"'/odom' silent for 1\.000 s from t = 5\.000 s to 6\.000 s"
    ) as record:
        runs = read_bag(bag)
    assert "5 grid samples dropped" in str(record[0].message)
    assert runs.ids == ("gap#1", "gap#2")
    np.testing.assert_allclose(runs[0].t, GRID[:25], atol=1e-9)  # .. 4.82 s
    np.testing.assert_allclose(runs[1].t, GRID[30:], atol=1e-9)  # 6.02 s ..
    # both pieces in the start frame of the bag, goal at the end of the last piece
    kept = np.concatenate([GRID[:25], GRID[30:]])
    expected = expected_table(kept, reference_scans())
    expected["dist"][25] = 0.0  # the first sample of a piece has no previous sample
    both = np.vstack([runs[0].raw, runs[1].raw])
    for name in BAG_VARIABLES:
        np.testing.assert_allclose(both[:, BAG_VARIABLES.index(name)], expected[name], atol=1e-6)


def test_explicit_goal_in_the_start_frame(tmp_path: Path) -> None:
    run = read_bag(write_bag(tmp_path / "run", "mcap", reference_messages()), goal="4,3")[0]
    x, y, theta = (run.raw[:, BAG_VARIABLES.index(n)] for n in ("x", "y", "theta"))
    np.testing.assert_allclose(run.raw[:, 7], np.hypot(4 - x, 3 - y), atol=1e-12)
    assert run.raw[0, 7] == pytest.approx(5.0)
    assert run.raw[0, 8] == pytest.approx(math.atan2(3, 4))
    np.testing.assert_allclose(
        run.raw[:, 8], wrap_angle(np.arctan2(3 - y, 4 - x) - theta), atol=1e-12
    )


def test_pose_stamped_odometry_differentiates_the_velocity(tmp_path: Path) -> None:
    messages = [pose_message(t) for t in ODOM_T] + reference_messages()[N_ODOM:]
    run = read_bag(write_bag(tmp_path / "pose", "ros1", messages), odom="/pose")[0]
    expected = expected_table(GRID, reference_scans())
    for name in ("x", "y", "theta", "dist", "laser_min"):
        np.testing.assert_allclose(run.raw[:, BAG_VARIABLES.index(name)], expected[name], atol=1e-6)
    # central differences are exact on the straight stretches, away from the corners
    for name in ("vx", "vy", "omega"):
        got = run.raw[:, BAG_VARIABLES.index(name)]
        inner = (np.abs(GRID - 6.0) > 0.1) & (np.abs(GRID - 12.0) > 0.1)
        np.testing.assert_allclose(got[inner], expected[name][inner], atol=1e-6)


def test_velocity_commands_are_held(tmp_path: Path) -> None:
    messages = [*reference_messages(), twist_message(1.0, 0.3, 0.0), twist_message(8.0, 0.0, 0.5)]
    runs = read_bag(write_bag(tmp_path / "cmd", "sqlite3", messages), cmd="/cmd_vel")
    assert runs.columns == (*BAG_VARIABLES, *HEALTH_VARIABLES, *CMD_VARIABLES)
    t = runs[0].t
    cmd_vx, cmd_omega = (runs[0].raw[:, runs.column(c)] for c in ("cmd_vx", "cmd_omega"))
    np.testing.assert_array_equal(cmd_vx, np.where((t >= 1.0) & (t < 8.0), 0.3, 0.0))
    np.testing.assert_array_equal(cmd_omega, np.where(t >= 8.0, 0.5, 0.0))


# ---------------------------------------------------------------------- labels


def expected_interval_labels(t: np.ndarray) -> list[str]:
    out = []
    for time in t:
        if time < 3.0:
            out.append("starting")
        elif time < 10.0:
            out.append("progress")
        elif time >= 14.0:
            out.append("finishing")
        else:
            out.append(NOMARK)
    return out


@pytest.mark.parametrize("offset", [0.0, float(EPOCH)], ids=["relative", "absolute"])
def test_labels_from_an_interval_csv(tmp_path: Path, offset: float) -> None:
    labels = tmp_path / "labels.csv"
    rows = [(0.0, 3.0, "starting"), (3.0, 10.0, "progress"), (14.0, 20.0, "finishing")]
    labels.write_text(
        "t_start,t_end,label\n" + "".join(f"{a + offset},{b + offset},{c}\n" for a, b, c in rows)
    )
    run = read_bag(write_bag(tmp_path / "run", "mcap", reference_messages()), labels=labels)[0]
    assert list(run.labels) == expected_interval_labels(run.t)


def test_labels_from_a_string_topic(tmp_path: Path) -> None:
    marks = [
        string_message(0.5, "starting"),
        string_message(7.1, "search"),
        string_message(9.0, ""),
        string_message(14.9, "finishing"),
    ]
    bag = write_bag(tmp_path / "run", "ros1", reference_messages() + marks)
    with pytest.warns(DataWarning, match=r"1 label mark of '/observer'.*t = 14\.900 s"):
        run = read_bag(bag, label_topic="/observer")[0]
    marked = {
        round(float(t), 2): str(lab)
        for t, lab in zip(run.t, run.labels, strict=True)
        if lab != NOMARK
    }
    assert marked == {0.62: "starting", 7.22: "search"}  # first sample at or after each mark


def test_label_file_per_trajectory_for_a_folder_of_bags(tmp_path: Path) -> None:
    folder = tmp_path / "bags"
    folder.mkdir()
    write_bag(folder / "a", "ros1", reference_messages())
    write_bag(folder / "b", "mcap", reference_messages())
    labels = tmp_path / "labels.csv"
    labels.write_text("trajectory,t_start,t_end,label\nb,0,3,starting\na,14,20,finishing\n")
    assert is_bag(folder)
    assert [p.name for p in find_bags(folder)] == ["a.bag", "b"]
    runs = read_bag(folder, labels=labels)
    assert runs.ids == ("a", "b")
    assert set(runs["a"].labels[runs["a"].t >= 14.0]) == {"finishing"}
    assert set(runs["b"].labels[runs["b"].t < 3.0]) == {"starting"}
    np.testing.assert_array_equal(runs["a"].raw, runs["b"].raw)


# ---------------------------------------------------------------------- errors


def test_truncated_bag_is_a_clear_error(tmp_path: Path, fmt: str) -> None:
    bag = write_bag(tmp_path / "cut", fmt, reference_messages())
    file = bag if bag.is_file() else next(p for p in bag.iterdir() if p.suffix in (".db3", ".mcap"))
    data = file.read_bytes()
    file.write_bytes(data[: len(data) // 2])
    with pytest.raises(
        InputError, match=r"cut.*cannot read the bag, it looks truncated or corrupt"
    ):
        read_bag(bag)


def test_missing_topic_lists_the_bag_topics(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "run", "sqlite3", reference_messages())
    with pytest.raises(
        InputError,
        match=r"run: the laser topic '/laser' .* is not in the bag; the bag has "
        r"/odom \(nav_msgs/msg/Odometry, 300 messages\), /scan \(sensor_msgs/msg/LaserScan, "
        r"147 messages\)\. Name the right topic with scan=",
    ):
        read_bag(bag, scan="/laser")


def test_wrong_topic_types_are_named(tmp_path: Path) -> None:
    messages = [*reference_messages()[:N_ODOM], string_message(1.0, "hello", topic="/scan")]
    messages += [scan_message(0, topic="/base_scan")]
    bag = write_bag(tmp_path / "run", "mcap", messages)
    with pytest.raises(
        InputError,
        match=r"laser topic '/scan' has type 'std_msgs/msg/String'; expected "
        r"sensor_msgs/msg/LaserScan \(topics of a fitting type: /base_scan\)",
    ):
        read_bag(bag)
    with pytest.raises(
        InputError,
        match=r"odometry topic '/base_scan' has type 'sensor_msgs/msg/LaserScan'; "
        r"expected nav_msgs/msg/Odometry or",
    ):
        read_bag(bag, odom="/base_scan", scan="/odom")


def test_topics_that_never_overlap(tmp_path: Path) -> None:
    messages = [odom_message(t) for t in ODOM_T[:100]]  # 0 .. 4.95 s
    messages += [scan_message(i) for i in range(100, N_SCAN)]  # 10.02 .. 14.82 s
    bag = write_bag(tmp_path / "apart", "ros1", messages)
    with pytest.raises(
        InputError,
        match=r"never overlap in time \('/odom' 0\.000–4\.950 s, '/scan' 10\.020–14\.820 s",
    ):
        read_bag(bag)


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("start,end,label\n0,1,starting\n", r"line 1: expected the header t_start,t_end,label"),
        (
            "t_start,t_end,label\n0,1,starting\n1,abc,progress\n",
            r"line 3, column 't_end': expected a finite time",
        ),
        (
            "t_start,t_end,label\n0,1,flying\n",
            r"line 2, column 'label': 'flying' is not in the label set",
        ),
        (
            "t_start,t_end,label\n0,5,starting\n4,6,progress\n",
            r"line 3: the interval \[4\.0, 6\.0\) overlaps the one on line 2",
        ),
        ("t_start,t_end,label\n2,1,starting\n", r"line 2: t_end 1\.0 is not after t_start 2\.0"),
        ("t_start,t_end,label\n0,1\n", r"line 2: expected 3 fields"),
    ],
)
def test_unreadable_label_file_names_file_and_line(tmp_path: Path, text: str, pattern: str) -> None:
    bag = write_bag(tmp_path / "run", "mcap", reference_messages())
    labels = tmp_path / "labels.csv"
    labels.write_text(text)
    with pytest.raises(InputError, match=r"labels\.csv.*" + pattern):
        read_bag(bag, labels=labels)


def test_unknown_label_on_the_topic(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "run", "mcap", [*reference_messages(), string_message(2.0, "dance")])
    with pytest.raises(InputError, match=r"'/observer', message at t = 2\.000 s: label 'dance'"):
        read_bag(bag, label_topic="/observer")


def test_not_a_bag(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(InputError, match=r"not a bag and not a folder holding bags"):
        read_bag(tmp_path)
    with pytest.raises(InputError, match=r"no such file or folder"):
        read_bag(tmp_path / "missing.bag")


# ---------------------------------------------------------------------- options and kernels


def test_bag_topics_from_a_toml_table() -> None:
    table = {
        "odom": "/odometry/filtered",
        "scan": "/base_scan",
        "cmd": "/cmd_vel",
        "rate_hz": 10,
        "goal": [10.0, 0.5],
    }
    topics = BagTopics.from_mapping(table)
    assert topics.goal == (10.0, 0.5)
    assert topics.rate_hz == 10.0
    assert topics.scan_window == 0.25
    assert BagTopics.from_mapping(topics.to_mapping()) == topics
    assert topics.options()["odom"] == "/odometry/filtered"
    with pytest.raises(ConfigError, match=r"unknown keys in \[bag\]: \['laser'\]"):
        BagTopics.from_mapping({"laser": "/scan"})
    with pytest.raises(ConfigError, match=r"goal must be two finite numbers"):
        BagTopics.from_mapping({"goal": [1.0]})
    with pytest.raises(ConfigError, match=r"time_source must be one of"):
        BagTopics.from_mapping({"time_source": "wall"})
    with pytest.raises(ConfigError, match=r"rate_hz must be a positive number"):
        BagTopics.from_mapping({"rate_hz": 0})


def test_is_bag(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "r2", "sqlite3", reference_messages()[:5])
    assert is_bag(bag)
    assert is_bag(tmp_path)
    (tmp_path / "log.csv").write_text("trajectory,t\n")
    assert not is_bag(tmp_path)  # a folder with CSV logs is read by load_logs
    assert not is_bag(tmp_path / "log.csv")
    assert not is_bag(tmp_path / "none.bag")


def test_kernels_against_brute_force() -> None:
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0, 10, 40))
    grid = np.linspace(-0.5, 10.5, 301)
    index, distance = nearest(t, grid)
    brute = np.array([np.argmin(np.abs(t - g)) for g in grid])
    np.testing.assert_array_equal(index, brute)
    np.testing.assert_allclose(distance, np.abs(t[brute] - grid))
    cov = covered(t, grid, 0.4)
    for g, c in zip(grid, cov, strict=True):
        before, after = t[t <= g], t[t >= g]
        ok = before.size > 0 and after.size > 0 and (after[0] - before[-1] <= 0.4)
        assert c == ok


# ---------------------------------------------------------------------- the simulator


def test_simulated_run_round_trips_through_a_bag(tmp_path: Path) -> None:
    """A simulated run written with write_bag reads back as the simulator recorded it.

    This pins the conventions shared with the simulator: x, y, theta in the start frame
    (theta wrapped), vx, vy in the start frame, dist between consecutive samples,
    goal_bearing relative to the heading, labels on their samples.
    """
    from introspect.scan import SCAN_VARIABLES, summarise_scan
    from introspect.simulate import RobotConfig, generate_run
    from introspect.simulate.robot import beam_angles
    from introspect.simulate.world import cast_rays

    run = generate_run(0, seed=1)
    rec = run.trajectory
    robot = RobotConfig()
    angles = beam_angles(robot)
    world = run.world
    scans = np.array(
        [
            cast_rays(p[:2], angles + p[2], world.discs, world.segments, robot.max_range)
            for p in run.path
        ]
    )
    goal = rec.raw[0, 7] * np.array([math.cos(rec.raw[0, 8]), math.sin(rec.raw[0, 8])])
    bag = write_bag_from_arrays(
        tmp_path / "sim",
        t=rec.t,
        pose=rec.raw[:, :3],
        velocity=rec.raw[:, 3:6],
        ranges=scans,
        angles=angles,
        max_range=robot.max_range,
        labels=rec.labels,
    )
    back = read_bag(bag, goal=(float(goal[0]), float(goal[1])), label_topic="/observer")
    assert back.ids == ("sim",)
    got = back[0]
    np.testing.assert_allclose(got.t, rec.t, atol=1e-9)
    for name in POSE_VARIABLES:
        j = BAG_VARIABLES.index(name)
        np.testing.assert_allclose(got.raw[:, j], rec.raw[:, j], atol=1e-9, err_msg=name)
    np.testing.assert_array_equal(got.labels, rec.labels)
    # Every laser variable matches the summary of the ranges written (as float32, like
    # a LaserScan). The simulator's beams lie on the ±15° sector edges, which float32
    # beam angles move by ~5e-8 rad; summarise_scan's edge tolerance absorbs that.
    ref = summarise_scan(scans.astype(np.float32), angles, max_range=robot.max_range)
    for name in SCAN_VARIABLES:
        j = BAG_VARIABLES.index(name)
        np.testing.assert_allclose(got.raw[:, j], ref[name], atol=1e-6, err_msg=name)


# ---------------------------------------------------------------------- inputs


def test_bare_mcap_file_and_lists_of_bags(tmp_path: Path) -> None:
    folder = write_bag(tmp_path / "r2", "mcap", reference_messages())
    bare = next(folder.glob("*.mcap"))
    expected = read_bag(folder)[0].raw
    np.testing.assert_array_equal(read_bag(bare)[0].raw, expected)
    runs = read_bag([folder, bare], trajectory_id=["first", "second"])
    assert runs.ids == ("first", "second")
    with pytest.raises(InputError, match=r"would both be trajectory 'r2'"):
        read_bag([folder, bare])
    with pytest.raises(ConfigError, match=r"either as a CSV of intervals .* not both"):
        read_bag(folder, labels=tmp_path / "x.csv", label_topic="/observer")


def test_some_zero_header_stamps_are_dropped(tmp_path: Path) -> None:
    messages = reference_messages()
    messages[50] = odom_message(ODOM_T[50], stamp=-1.0)  # header stamp 0 at 2.5 s
    messages[90] = odom_message(ODOM_T[90], stamp=-1.0)
    bag = write_bag(tmp_path / "run", "sqlite3", messages)
    with pytest.warns(
        DataWarning,
        match=r"'/odom' \(header stamps\): dropped 2 messages of 300 "
        r"\(2 with a zero header stamp\)",
    ):
        run = read_bag(bag)[0]
    assert_table(run, (*BAG_VARIABLES, *HEALTH_VARIABLES), expected_table(GRID, reference_scans()))


def test_write_bag_refuses_bad_input(tmp_path: Path) -> None:
    kwargs: dict[str, Any] = {
        "t": [0.0, 0.2],
        "pose": np.zeros((2, 3)),
        "velocity": np.zeros((2, 3)),
        "ranges": np.ones((2, 3)),
        "angles": [-0.1, 0.0, 0.1],
        "max_range": 5.0,
    }
    write_bag_from_arrays(tmp_path / "ok", **kwargs)
    with pytest.raises(ConfigError, match=r"exists already"):
        write_bag_from_arrays(tmp_path / "ok", **kwargs)
    with pytest.raises(ConfigError, match=r"pose must have shape \(2, 3\)"):
        write_bag_from_arrays(tmp_path / "bad", **{**kwargs, "pose": np.zeros((3, 3))})
    with pytest.raises(ConfigError, match=r"evenly spaced"):
        write_bag_from_arrays(tmp_path / "bad", **{**kwargs, "angles": [-0.1, 0.0, 0.2]})
