"""Each source kind (video, folder, ROS1 bag, ROS2 bag) and each bad input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from vswarm_train.label.sources import (
    BagSource,
    FolderSource,
    SourceError,
    VideoSource,
    open_source,
)


def _frames(n=6, h=48, w=64):
    return [np.full((h, w), 20 * i, np.uint8) for i in range(n)]


def _write_folder(folder, frames, names=None):
    folder.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / (names[i] if names else f"img{i}.png")), f)


def test_folder_natural_sort(tmp_path):
    frames = _frames(11)
    _write_folder(tmp_path / "f", frames, [f"img{i}.png" for i in range(11)])
    src = open_source(tmp_path / "f")
    assert isinstance(src, FolderSource) and src.name == "f"
    got = [fr.image[0, 0] for fr in src.frames()]
    assert got == [f[0, 0] for f in frames]  # img2 before img10


def test_video(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for f in _frames(8):
        writer.write(cv2.cvtColor(f, cv2.COLOR_GRAY2BGR))
    writer.release()
    src = open_source(path)
    assert isinstance(src, VideoSource) and src.fps == pytest.approx(10)
    frames = list(src.frames())
    assert [f.index for f in frames] == list(range(8))
    assert frames[3].time == pytest.approx(0.3) and frames[5].image.shape == (48, 64)
    assert abs(int(frames[5].image.mean()) - 100) <= 3


def _image_msg(ts, kind, img, sec, encoding="mono8", ros1=False):
    Image = ts.types["sensor_msgs/msg/Image"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    header = (
        Header(seq=0, stamp=Time(sec=sec, nanosec=0), frame_id="cam")
        if ros1
        else Header(stamp=Time(sec=sec, nanosec=0), frame_id="cam")
    )
    if kind == "compressed":
        msg_t = ts.types["sensor_msgs/msg/CompressedImage"]
        data = np.frombuffer(cv2.imencode(".png", img)[1].tobytes(), np.uint8)
        return msg_t(header=header, format="png", data=data), msg_t.__msgtype__
    if encoding == "bgr8":
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    elif encoding == "mono16":
        img = img.astype(np.uint16) * 256
    h, w = img.shape[:2]
    step = img.strides[0]
    data = np.frombuffer(img.tobytes(), np.uint8)
    msg = Image(
        header=header, height=h, width=w, encoding=encoding, is_bigendian=0, step=step, data=data
    )
    return msg, Image.__msgtype__


def write_ros2_bag(path, frames, kind="raw", encoding="mono8", topic="/cam0/image_raw"):
    from rosbags.rosbag2 import Writer

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(path, version=8) as writer:
        conn = None
        for i, f in enumerate(frames):
            msg, msgtype = _image_msg(ts, kind, f, 100 + i, encoding)
            conn = conn or writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(conn, (100 + i) * 10**9, ts.serialize_cdr(msg, msgtype))


def write_ros1_bag(path, frames, kind="raw", encoding="mono8", topic="/cam0/image_raw"):
    from rosbags.rosbag1 import Writer

    ts = get_typestore(Stores.ROS1_NOETIC)
    with Writer(path) as writer:
        conn = None
        for i, f in enumerate(frames):
            msg, msgtype = _image_msg(ts, kind, f, 100 + i, encoding, ros1=True)
            conn = conn or writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(conn, (100 + i) * 10**9, ts.serialize_ros1(msg, msgtype))


@pytest.mark.parametrize(
    ("writer", "kind", "encoding"),
    [
        (write_ros1_bag, "raw", "mono8"),
        (write_ros1_bag, "raw", "bgr8"),
        (write_ros1_bag, "compressed", ""),
        (write_ros2_bag, "raw", "mono8"),
        (write_ros2_bag, "raw", "mono16"),
        (write_ros2_bag, "compressed", ""),
    ],
)
def test_bags(tmp_path, writer, kind, encoding):
    frames = _frames(5)
    path = tmp_path / ("flight.bag" if writer is write_ros1_bag else "flight2")
    writer(path, frames, kind, encoding or "mono8")
    src = open_source(path, topic="/cam0/image_raw")
    assert isinstance(src, BagSource) and len(src) == 5
    got = list(src.frames())
    assert [g.time for g in got] == pytest.approx([0, 1, 2, 3, 4])  # header.stamp, from the first
    assert [int(g.image[0, 0]) for g in got] == [int(f[0, 0]) for f in frames]


def test_bag_without_the_topic(tmp_path):
    write_ros1_bag(tmp_path / "b.bag", _frames(2), topic="/other")
    with pytest.raises(SourceError, match=r"b\.bag: no image topic '/cam0/image_raw'.*/other"):
        open_source(tmp_path / "b.bag", topic="/cam0/image_raw")
    assert open_source(tmp_path / "b.bag").topic == "/other"  # the only image topic


@pytest.mark.parametrize(
    ("make", "problem"),
    [
        (lambda p: p / "missing.mp4", "no such file"),
        (
            lambda p: (p / "junk.mp4").write_bytes(b"not a video at all" * 100) and p / "junk.mp4",
            "video",
        ),
        (lambda p: (p / "empty").mkdir() or p / "empty", "no images"),
        (lambda p: (p / "bad.bag").write_bytes(b"\0" * 64) and p / "bad.bag", "ROS bag"),
    ],
)
def test_bad_sources_name_the_file(tmp_path, make, problem):
    path = make(tmp_path)
    with pytest.raises(SourceError, match=problem) as info:
        open_source(path)
    assert str(path) in str(info.value)


def test_differing_frame_sizes(tmp_path):
    folder = tmp_path / "f"
    _write_folder(folder, [*_frames(2), np.zeros((10, 10), np.uint8)])
    with pytest.raises(SourceError, match=r"img2\.png: image is 10x10, earlier images 64x48"):
        list(open_source(folder).frames())


def test_corrupt_image_is_skipped_and_counted(tmp_path):
    folder = tmp_path / "f"
    _write_folder(folder, _frames(4))
    (folder / "img2.png").write_bytes(b"garbage")
    src = open_source(folder)
    warnings = []
    src.on_warning = warnings.append
    assert [f.index for f in src.frames()] == [0, 1, 3]
    assert src.corrupt_frames == 1 and "img2.png" in warnings[0]


def test_corrupt_frame_mid_video_is_skipped_and_counted(tmp_path):
    """An MJPG video whose 6th JPEG is overwritten: frame 5 is skipped with a warning naming
    the file, and the later frames keep their own indices."""
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for f in _frames(10):
        writer.write(cv2.cvtColor(f, cv2.COLOR_GRAY2BGR))
    writer.release()
    data = bytearray(path.read_bytes())
    starts = [i for i in range(len(data) - 1) if data[i] == 0xFF and data[i + 1] == 0xD8]
    data[starts[5] : starts[5] + 200] = bytes(200)
    path.write_bytes(bytes(data))
    src = open_source(path)
    warnings = []
    src.on_warning = warnings.append
    frames = list(src.frames())
    assert [f.index for f in frames] == [0, 1, 2, 3, 4, 6, 7, 8, 9]
    assert abs(int(frames[5].image.mean()) - 120) <= 3  # frame 6 is frame 6
    assert src.corrupt_frames == 1 and "clip.avi: frame 5" in warnings[0]
