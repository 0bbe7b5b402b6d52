"""ROS 2 (MCAP, SQLite3) and ROS 1 bags as logs: the CarMaker log written as bags by the tests
themselves (rosbags' writers) gives the same metrics as the same data as CSV; bad maps and
unknown topics or fields are one-line errors naming them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("rosbags")

from study.logs import LogError, import_logs, load_map, read_log  # noqa: E402
from vehicle.config import ConfigError  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
LOG = ROOT / "tests/data/carmaker/lc_turning.csv"
MAP = ROOT / "examples/carmaker/map.toml"
VEHICLE = ROOT / "examples/carmaker/vehicle.toml"
ESTIMATOR_VEHICLE = ROOT / "examples/carmaker/estimator_vehicle.toml"
#: The slice of the CarMaker log written as a bag: the lane change's first part [s].
SLICE_S = (3.0, 8.0)
#: Unix time of the bag's start [ns] (a real bag's stamps are Unix times).
T0_NS = 1_700_000_000_123_456_789
#: The IMU and speed messages reach the recorder this late after their header stamp [ns]:
#: only the header stamp gives the CSV's times.
LATENCY_NS = 2_000_000

BAG_MAP = """\
# The CarMaker slice as a ROS bag (written by the tests).
[channels.road_wheel_angle]
topic = "/vehicle/steering"        # std_msgs/msg/Float64: no header, the bag's receive time
field = "data"
unit = "rad"

[channels.ax]
topic = "/imu/data"                # sensor_msgs/msg/Imu
field = "linear_acceleration.x"
unit = "m/s^2"

[channels.ay]
topic = "/imu/data"
field = "linear_acceleration.y"
unit = "m/s^2"

[channels.yaw_rate]
topic = "/imu/data"
field = "angular_velocity.z"
unit = "rad/s"

[channels.vx]
topic = "/vehicle/twist"           # geometry_msgs/msg/TwistStamped
field = "twist.linear.x"
unit = "m/s"

[truth.true_vy]
topic = "/vehicle/twist"
field = "twist.linear.y"
unit = "m/s"

[truth.true_vx]
topic = "/vehicle/twist"
field = "twist.linear.x"
unit = "m/s"

[truth.true_yaw_rate]
topic = "/vehicle/twist"
field = "twist.angular.z"
unit = "rad/s"

[truth.true_sideslip]
topic = "/truth/sideslip"
field = "data"
unit = "rad"

[run]
manoeuvre = "lane_change_turn"
mu = 0.9
"""


def _slice() -> tuple[pd.DataFrame, np.ndarray]:
    """The CarMaker rows of :data:`SLICE_S`, and their times from the first [ns, integer]."""
    raw = pd.read_csv(LOG)
    rows = raw[(raw["Time"] >= SLICE_S[0]) & (raw["Time"] < SLICE_S[1])].reset_index(drop=True)
    ns = np.rint(rows["Time"].to_numpy() * 1e9).astype(np.int64)
    return rows, ns - ns[0]


def _csv_log(folder: Path) -> tuple[Path, Path]:
    """The slice as CSV, with the CarMaker map less its segments (they are of the whole log)."""
    rows, ns = _slice()
    rows = rows.assign(Time=ns / 1e9)  # as the bag's reader computes its times
    folder.mkdir()
    log = folder / "log.csv"
    rows.to_csv(log, index=False)
    text = MAP.read_text()
    cmap = folder / "map.toml"
    cmap.write_text(text[:text.index("[[segments]]")])
    return log, cmap


def _messages(store, ros1: bool):
    """(topic, msgtype, receive time [ns], message) of the slice, in time order."""
    T = store.types
    rows, ns = _slice()
    col = {c: rows[c].to_numpy(dtype=float) for c in rows.columns}
    # The two front road-wheel angles averaged as the CSV's map averages them.
    steer = np.mean([col["Car.SteerAngleFL"], col["Car.SteerAngleFR"]], axis=0)
    zeros9 = np.zeros(9)
    vec = T["geometry_msgs/msg/Vector3"]
    f64 = T["std_msgs/msg/Float64"]
    out = []
    for i in range(len(rows)):
        stamp = int(T0_NS + ns[i])
        sec, nanosec = divmod(stamp, 1_000_000_000)
        hdr = {"stamp": T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
               "frame_id": "base_link"}
        if ros1:
            hdr["seq"] = i
        header = T["std_msgs/msg/Header"](**hdr)
        imu = T["sensor_msgs/msg/Imu"](
            header=header, orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0,
                                                                         w=1.0),
            orientation_covariance=zeros9,
            angular_velocity=vec(x=0.0, y=0.0, z=col["Car.YawRate"][i]),
            angular_velocity_covariance=zeros9,
            linear_acceleration=vec(x=col["Car.ax"][i], y=col["Car.ay"][i], z=9.81),
            linear_acceleration_covariance=zeros9)
        twist = T["geometry_msgs/msg/TwistStamped"](
            header=header, twist=T["geometry_msgs/msg/Twist"](
                linear=vec(x=col["Car.vx"][i], y=col["Car.vy"][i], z=0.0),
                angular=vec(x=0.0, y=0.0, z=col["Car.YawRate"][i])))
        out += [("/vehicle/steering", "std_msgs/msg/Float64", stamp, f64(data=steer[i])),
                ("/truth/sideslip", "std_msgs/msg/Float64", stamp,
                 f64(data=col["Car.SideSlipAngle"][i])),
                ("/imu/data", "sensor_msgs/msg/Imu", stamp + LATENCY_NS, imu),
                ("/vehicle/twist", "geometry_msgs/msg/TwistStamped", stamp + LATENCY_NS, twist)]
    return sorted(out, key=lambda m: m[2])


def write_bag(path: Path, kind: str) -> Path:
    """The slice as a bag: ``mcap`` or ``sqlite3`` (ROS 2 folder) or ``ros1`` (``.bag``)."""
    from rosbags.typesys import Stores, get_typestore

    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "ros1":
        from rosbags.rosbag1 import Writer

        store = get_typestore(Stores.ROS1_NOETIC)
        writer = Writer(path)
        serialize = store.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        store = get_typestore(Stores.ROS2_HUMBLE)
        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer(path, version=9, storage_plugin=plugin)
        serialize = store.serialize_cdr
    with writer:
        conns = {}
        for topic, msgtype, received, msg in _messages(store, kind == "ros1"):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(conns[topic], received, serialize(msg, msgtype))
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    """The slice as CSV (with its map) and as bags of every kind (with the bag map)."""
    d = tmp_path_factory.mktemp("bags")
    csv_log, csv_map = _csv_log(d / "csv")
    bag_map = d / "bag.toml"
    bag_map.write_text(BAG_MAP)
    # Every log is named "log": the cells (the file's stem) are the same for every kind.
    out = {"csv": csv_log, "csv_map": csv_map, "bag_map": bag_map,
           "mcap": write_bag(d / "mcap" / "log", "mcap"),
           "sqlite3": write_bag(d / "sqlite3" / "log", "sqlite3"),
           "ros1": write_bag(d / "ros1" / "log.bag", "ros1")}
    out["mcap_file"] = out["mcap"] / "log.mcap"  # the folder's storage file on its own
    return out


def _run(args: list[str]) -> None:
    from typer.testing import CliRunner

    from study.cli import app

    res = CliRunner().invoke(app, ["run", *args, "--vehicle", str(VEHICLE),
                                   "--estimator-vehicle", str(ESTIMATOR_VEHICLE),
                                   "--estimators", "kinematic,ekf,luenberger", "--workers", "1",
                                   "-q"])
    assert res.exit_code == 0, res.output


def _values(out: Path) -> pd.Series:
    m = pd.read_csv(out / "metrics.csv")
    return m.set_index(["estimator", "cell", "metric"])["value"].sort_index()


@pytest.fixture(scope="module")
def csv_metrics(logs, tmp_path_factory) -> pd.Series:
    out = tmp_path_factory.mktemp("out") / "csv"
    _run(["--log", str(logs["csv"]), "--map", str(logs["csv_map"]), "--out", str(out)])
    return _values(out)


@pytest.mark.parametrize("kind", ["mcap", "sqlite3", "ros1"])
def test_study_run_on_a_bag_gives_the_csv_metrics(logs, csv_metrics, kind, tmp_path):
    out = tmp_path / kind
    _run(["--log", str(logs[kind]), "--map", str(logs["bag_map"]), "--out", str(out)])
    bag = _values(out)
    assert list(bag.index) == list(csv_metrics.index)
    rmse = bag.xs("rmse_vy", level="metric")
    assert len(rmse) == 3 and np.isfinite(rmse).all() and (rmse < 0.05).all()
    np.testing.assert_allclose(bag.to_numpy(), csv_metrics.to_numpy(), rtol=0, atol=1e-9)
    report = (out / "report.md").read_text()
    assert "header stamps for /imu/data, /vehicle/twist" in report


@pytest.mark.parametrize("kind", ["mcap", "mcap_file", "sqlite3", "ros1"])
def test_bag_import_equals_the_csv_import(logs, kind):
    ref = import_logs([logs["csv"]], logs["csv_map"], VEHICLE)
    res = import_logs([logs[kind]], logs["bag_map"], VEHICLE)
    # Header stamps (the IMU and speed arrive 2 ms late) and receive times (the steering's
    # Float64) on one 200 Hz grid: the samples are the CSV's, bit for bit.
    pd.testing.assert_frame_equal(res.dataset.samples, ref.dataset.samples, check_exact=True)
    assert res.channels == ref.channels == ("steering_wheel_angle", "ax", "ay", "yaw_rate",
                                            "vx")
    assert ref.warnings == ()
    (note,) = res.warnings
    assert note.channel == "t" and str(note).startswith(f"{logs[kind]}: t: time stamps: ")
    assert ("header stamps for /imu/data, /vehicle/twist; the bag's receive time for "
            "/vehicle/steering (std_msgs/msg/Float64), /truth/sideslip (std_msgs/msg/Float64) "
            "(no header); in seconds from the bag's start (1700000000.123456789 s Unix time)"
            ) in note.problem


def test_bag_signals_have_their_own_time_stamps(logs):
    raw = read_log(logs["ros1"], fields=load_map(logs["bag_map"]).bag_fields)
    assert raw.format == "rosbag"
    ay = raw.signals["/imu/data:linear_acceleration.y"]
    steer = raw.signals["/vehicle/steering:data"]
    rows, ns = _slice()
    np.testing.assert_array_equal(ay.t, ns / 1e9)
    np.testing.assert_array_equal(steer.t, ns / 1e9)
    np.testing.assert_array_equal(ay.values, rows["Car.ay"].to_numpy())


def test_generic_field_paths_with_indices(logs):
    from study.logs.rosbag import BagField

    fields = [BagField("/imu/data", "orientation.w"),
              BagField("/imu/data", "linear_acceleration_covariance[8]"),
              BagField("/imu/data", "header.stamp.nanosec")]
    raw = read_log(logs["mcap"], fields=fields)
    assert (raw.signals["/imu/data:orientation.w"].values == 1.0).all()
    assert (raw.signals["/imu/data:linear_acceleration_covariance[8]"].values == 0.0).all()
    assert raw.signals["/imu/data:header.stamp.nanosec"].values[0] == 123_456_789


# --- errors ---------------------------------------------------------------------------------

def _bag_map(tmp_path: Path, old: str, new: str) -> Path:
    assert old in BAG_MAP
    path = tmp_path / "map.toml"
    path.write_text(BAG_MAP.replace(old, new))
    return path


def test_unknown_topic_lists_the_bags_topics(logs, tmp_path):
    cmap = _bag_map(tmp_path, 'topic = "/imu/data"                # sensor_msgs/msg/Imu',
                    'topic = "/imu/dat"')
    with pytest.raises(LogError) as err:
        import_logs([logs["mcap"]], cmap, VEHICLE)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(f"{logs['mcap']}: topic '/imu/dat' for channels.ax not in the bag "
                          "(close: /imu/data)")
    assert ("The bag has 4 topics: /imu/data (sensor_msgs/msg/Imu), /truth/sideslip "
            "(std_msgs/msg/Float64), /vehicle/steering (std_msgs/msg/Float64), /vehicle/twist "
            "(geometry_msgs/msg/TwistStamped)") in msg


@pytest.mark.parametrize("field, why", [
    ("linear_acceleration.q", "geometry_msgs/msg/Vector3 has no field 'q' (it has x, y, z)"),
    ("linear_accel.y", "sensor_msgs/msg/Imu has no field 'linear_accel'"),
    ("linear_acceleration", "linear_acceleration is a message (geometry_msgs/msg/Vector3), "
                            "not a number"),
    ("orientation_covariance", "orientation_covariance is an array: give an index"),
    ("orientation_covariance[9]", "orientation_covariance has 9 elements, index 9 is beyond"),
    ("header.frame_id", "header.frame_id is a string, not a number"),
])
def test_unknown_field_lists_the_messages_fields(logs, tmp_path, field, why):
    cmap = _bag_map(tmp_path, 'field = "linear_acceleration.y"', f'field = "{field}"')
    with pytest.raises(LogError) as err:
        import_logs([logs["ros1"]], cmap, VEHICLE)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(f"{logs['ros1']}: field '{field}' for channels.ay not in topic "
                          "'/imu/data' (sensor_msgs/msg/Imu): ")
    assert why in msg
    assert ("Its fields: header.seq, header.stamp.sec, header.stamp.nanosec, orientation.x, "
            "orientation.y, orientation.z, orientation.w, orientation_covariance[0..8], "
            "angular_velocity.x") in msg


def test_a_map_of_topics_on_a_csv_and_of_columns_on_a_bag(logs):
    with pytest.raises(LogError, match=r"log.csv: the map names ROS topics \(topic "
                       r"'/vehicle/steering', field 'data' for channels.road_wheel_angle\), "
                       r"but this is a csv file, with columns"):
        import_logs([logs["csv"]], logs["bag_map"], VEHICLE)
    with pytest.raises(LogError, match=r"log: a ROS bag has topics, not columns, but the map "
                       r"names columns: give each channel topic and field.*The bag's topics: "
                       r"/imu/data \(sensor_msgs/msg/Imu\)"):
        import_logs([logs["sqlite3"]], logs["csv_map"], VEHICLE)


@pytest.mark.parametrize("old, new, match", [
    ('[channels.ax]\ntopic = "/imu/data"                # sensor_msgs/msg/Imu\n'
     'field = "linear_acceleration.x"',
     '[channels.ax]\ncolumn = "Car.ax"',
     "channels.ax: column in a map of ROS topics .channels.road_wheel_angle has topic and "
     "field.: a map is for files .column. or for bags .topic, field."),
    ('[run]', '[time]\ncolumn = "Time"\n\n[run]',
     "time.column: a map of ROS topics takes its time from the messages"),
    ('field = "data"\nunit = "rad"\n\n[channels.ax]',
     'field = "data"\ncolumn = "x"\nunit = "rad"\n\n[channels.ax]',
     "channels.road_wheel_angle: give column .a file's. or topic and field .a ROS bag's., "
     "not both"),
    ('field = "data"\nunit = "rad"\n\n[channels.ax]', 'unit = "rad"\n\n[channels.ax]',
     "channels.road_wheel_angle.field: missing required key"),
])
def test_map_errors_of_bag_maps(tmp_path, old, new, match):
    with pytest.raises(ConfigError, match=match):
        load_map(_bag_map(tmp_path, old, new))


def test_bag_formats_told_by_extension_and_folder(logs, tmp_path):
    from study.logs.readers import choose_format

    for kind in ("mcap", "mcap_file", "sqlite3", "ros1"):
        assert choose_format(logs[kind]) == "rosbag"
    (tmp_path / "empty").mkdir()
    with pytest.raises(LogError, match="empty: a folder without metadata.yaml"):
        choose_format(tmp_path / "empty")
    fake = tmp_path / "fake.bag"
    fake.write_text("Time,ay\n0,1\n")
    with pytest.raises(LogError, match="fake.bag: the extension says rosbag but the content is "
                       "csv"):
        choose_format(fake)


def test_readme_bag_map_is_a_valid_map(tmp_path):
    import re

    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text[text.index("## Logs from real cars"):]
    block = re.search(r"```toml\n(\[channels\]\nay = \{topic.*?)```", section, re.S).group(1)
    path = tmp_path / "bag_map.toml"
    path.write_text(block)
    cmap = load_map(path)
    assert cmap.channels["ay"].topic == "/imu/data"
    assert cmap.channels["ay"].field == ("linear_acceleration.y",)
    assert {f.key for f in cmap.bag_fields} == {"channels.ay", "channels.yaw_rate",
                                               "channels.vx", "channels.steering_wheel_angle",
                                               "truth.true_vy"}


def test_damaged_bags_are_one_line_errors(tmp_path):
    from study.logs.rosbag import BagField

    want = [BagField("/imu/data", "linear_acceleration.y", "channels.ay")]
    mcap = tmp_path / "cut.mcap"
    mcap.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 16)
    ros1 = tmp_path / "cut.bag"
    ros1.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 16)
    folder = tmp_path / "bad"
    folder.mkdir()
    (folder / "metadata.yaml").write_text("not: a bag\n")
    for path in (mcap, ros1, folder):
        with pytest.raises(LogError, match=rf"^{path}: not a readable ROS bag \(.*\)$"):
            read_log(path, fields=want)
