"""Writes rosbag2/: ROS 2 bags in the sqlite3 storage (metadata.yaml + .db3), the default
from Foxy to Humble, with the `rosbags` package's writer (PyPI: rosbags, pillow):

    python -m venv /tmp/rb && /tmp/rb/bin/pip install rosbags pillow
    /tmp/rb/bin/python make_rosbag2.py ../rosbag2

- `teleop_pick/`: 3 s, a 10 Hz CompressedImage camera (32x24 JPEGs of a red square moving
  right), 50 Hz PoseStamped end effector, 5 Hz TwistStamped command and Float32 gripper
  command, the instruction on /task/instruction.
- `split_bag/`: the same recording split into two .db3 files (rosbag2's --max-bag-duration),
  one episode.
"""

import io
import pathlib
import shutil
import sqlite3
import sys

from PIL import Image
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

T0 = 1_715_000_000_000_000_000
MS = 1_000_000
TS = get_typestore(Stores.ROS2_HUMBLE)
Header = TS.types["std_msgs/msg/Header"]
Time = TS.types["builtin_interfaces/msg/Time"]
Compressed = TS.types["sensor_msgs/msg/CompressedImage"]
Pose = TS.types["geometry_msgs/msg/Pose"]
PoseStamped = TS.types["geometry_msgs/msg/PoseStamped"]
Point = TS.types["geometry_msgs/msg/Point"]
Quaternion = TS.types["geometry_msgs/msg/Quaternion"]
Twist = TS.types["geometry_msgs/msg/Twist"]
TwistStamped = TS.types["geometry_msgs/msg/TwistStamped"]
Vector3 = TS.types["geometry_msgs/msg/Vector3"]
Float32 = TS.types["std_msgs/msg/Float32"]
String = TS.types["std_msgs/msg/String"]


def header(t):
    return Header(stamp=Time(sec=(T0 + t) // 10**9, nanosec=(T0 + t) % 10**9), frame_id="base")


def frame(k):
    image = Image.new("RGB", (32, 24), (200, 200, 200))
    for x in range(4 + k % 20, 10 + k % 20):
        for y in range(8, 14):
            image.putpixel((x, y), (220, 20, 20))
    out = io.BytesIO()
    image.save(out, "JPEG", quality=90)
    return out.getvalue()


def messages(seconds=3):
    out = []
    for k in range(seconds * 10):
        t = k * 100 * MS
        msg = Compressed(header=header(t), format="jpeg", data=__import__("numpy").frombuffer(frame(k), dtype="uint8"))
        out.append(("/camera/color/image_raw/compressed", "sensor_msgs/msg/CompressedImage", t + 10 * MS, msg))
    for k in range(seconds * 50):
        t = k * 20 * MS
        pose = Pose(position=Point(x=0.3 + k * 1e-3, y=0.0, z=0.2), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
        out.append(("/eef_pose", "geometry_msgs/msg/PoseStamped", t + MS // 2, PoseStamped(header=header(t), pose=pose)))
    for k in range(seconds * 5 + 1):
        t = k * 200 * MS
        twist = Twist(linear=Vector3(x=0.01, y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=0.1))
        out.append(("/cmd_twist", "geometry_msgs/msg/TwistStamped", t + MS // 3, TwistStamped(header=header(t), twist=twist)))
        out.append(("/gripper_cmd", "std_msgs/msg/Float32", t + MS // 3, Float32(data=1.0 if k < 5 else 0.0)))
    out.append(("/task/instruction", "std_msgs/msg/String", 10 * MS, String(data="push the red block to the right")))
    out.sort(key=lambda m: m[2])
    return out


def write(path, msgs):
    if path.exists():
        shutil.rmtree(path)
    with Writer(path, version=8, storage_plugin=StoragePlugin.SQLITE3) as writer:
        connections = {}
        for topic, msgtype, t, msg in msgs:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=TS)
            writer.write(connections[topic], T0 + t, TS.serialize_cdr(msg, msgtype))


def main():
    out = pathlib.Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    msgs = messages()
    write(out / "teleop_pick", msgs)
    # A split bag: the second half in a second .db3, listed in metadata.yaml.
    split = out / "split_bag"
    first = [m for m in msgs if m[2] < 1500 * MS]
    second = [m for m in msgs if m[2] >= 1500 * MS]
    write(split, first)
    write(out / "_second", second)
    db = next((out / "_second").glob("*.db3"))
    shutil.move(str(db), split / "split_bag_1.db3")
    shutil.rmtree(out / "_second")
    meta = (split / "metadata.yaml").read_text()
    meta = meta.replace("- split_bag.db3", "- split_bag.db3\n  - split_bag_1.db3")
    (split / "metadata.yaml").write_text(meta)
    for bag in (out / "teleop_pick", split):
        for db in bag.glob("*.db3"):
            sqlite3.connect(db).execute("VACUUM").connection.close()


if __name__ == "__main__":
    main()
