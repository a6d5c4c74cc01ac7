"""Box conversions, YOLO/LabelMe/COCO/dataset-YAML reading and writing, atomic writes."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from pycocotools.coco import COCO

from vswarm_train.boxes import BoxXYXY
from vswarm_train.formats import (
    FormatError,
    coco_document,
    labelme_document,
    read_data_yaml,
    read_labelme,
    read_yolo,
    resolve_inside,
    write_data_yaml,
    write_json,
    write_yolo,
)
from vswarm_train.media import encode_png_gray


def test_yolo_conversion_hand_worked():
    """Box (100, 50)-(300, 150) in a 400x200 image: centre (200, 100) -> (0.5, 0.5); w 200/400."""
    box = BoxXYXY(100, 50, 300, 150)
    assert box.to_yolo(400, 200) == pytest.approx((0.5, 0.5, 0.5, 0.5))
    assert BoxXYXY.from_yolo(0.5, 0.5, 0.5, 0.5, 400, 200) == box


def test_iou_hand_worked():
    """Two 10x10 boxes offset by 5 px in x: intersection 50, union 150, IoU 1/3."""
    assert BoxXYXY(0, 0, 10, 10).iou(BoxXYXY(5, 0, 15, 10)) == pytest.approx(1 / 3)
    assert BoxXYXY(0, 0, 10, 10).iou(BoxXYXY(20, 20, 30, 30)) == 0.0


def test_yolo_round_trip_and_background(tmp_path):
    path = tmp_path / "a.txt"
    write_yolo(path, [BoxXYXY(10, 20, 30, 60)], 100, 100)
    (label,) = read_yolo(path)
    assert (label.class_id, label.cx, label.cy, label.w, label.h) == (0, 0.2, 0.4, 0.2, 0.4)
    write_yolo(path, [], 100, 100)
    assert path.read_text() == "" and read_yolo(path) == []
    assert read_yolo(tmp_path / "missing.txt") == []


@pytest.mark.parametrize(
    ("line", "problem"),
    [
        ("0 0.5 0.5 0.1", "expected"),
        ("0 0.5 0.5 0.1 0.1 0.9", "expected the 5 columns"),  # a score: detections only
        ("0 0.5 x 0.1 0.1", "not numbers"),
        ("0 1.5 0.5 0.1 0.1", "outside"),
    ],
)
def test_yolo_errors_name_file_and_line(tmp_path, line, problem):
    path = tmp_path / "bad.txt"
    path.write_text("0 0.5 0.5 0.1 0.1\n" + line + "\n")
    with pytest.raises(FormatError, match=rf"bad.txt:2: .*{problem}"):
        read_yolo(path)


def test_atomic_write_leaves_only_the_file(tmp_path):
    write_json(tmp_path / "x.json", {"a": 1})
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]


def test_labelme_document_fields(tmp_path):
    doc = labelme_document("../../images/f/frame_000001.png", 720, 540, [BoxXYXY(1, 2, 30, 40)])
    for key in (
        "version",
        "flags",
        "shapes",
        "imagePath",
        "imageData",
        "imageHeight",
        "imageWidth",
    ):
        assert key in doc
    shape = doc["shapes"][0]
    assert shape["shape_type"] == "rectangle" and shape["group_id"] is None
    assert shape["points"] == [[1, 2], [30, 40]] and doc["imageData"] is None
    write_json(tmp_path / "a.json", doc)
    boxes, w, h = read_labelme(tmp_path / "a.json")
    assert boxes == [BoxXYXY(1, 2, 30, 40)] and (w, h) == (720, 540)


def test_coco_document_loads_in_pycocotools(tmp_path):
    doc = coco_document(
        [("images/f/a.png", 720, 540, [BoxXYXY(10, 20, 40, 60)]), ("images/f/b.png", 720, 540, [])]
    )
    write_json(tmp_path / "c.json", doc)
    coco = COCO(str(tmp_path / "c.json"))
    (ann,) = coco.loadAnns(coco.getAnnIds())
    assert ann["bbox"] == [10, 20, 30, 40] and ann["area"] == 1200 and ann["iscrowd"] == 0
    assert len(coco.getImgIds()) == 2


def test_data_yaml_round_trip(tmp_path):
    write_data_yaml(tmp_path / "data.yaml", tmp_path, ["images/a"], ["images/b"])
    doc = read_data_yaml(tmp_path / "data.yaml")
    assert doc["train"] == ["images/a"] and doc["val"] == ["images/b"]
    assert doc["names"] == {0: "drone"} and doc["test"] == []


def test_yaml_is_data_not_code(tmp_path):
    path = tmp_path / "evil.yaml"
    path.write_text("train: !!python/object/apply:os.system ['echo hi']\n")
    with pytest.raises(FormatError, match=r"evil\.yaml"):
        read_data_yaml(path)


def test_paths_cannot_escape_the_dataset(tmp_path):
    assert resolve_inside(tmp_path, "images/a", tmp_path / "d.yaml") == tmp_path / "images" / "a"
    with pytest.raises(FormatError, match="escapes"):
        resolve_inside(tmp_path, "../../etc", tmp_path / "d.yaml")


def test_read_json_error_names_file(tmp_path):
    (tmp_path / "x.json").write_text("{nope")
    with pytest.raises(FormatError, match=r"x\.json"):
        read_labelme(tmp_path / "x.json")
    assert json.loads('{"a": 1}') == {"a": 1}


def test_png_writer_reads_back_exactly(tmp_path):
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (37, 53), dtype=np.uint8)
    image[10:20] = 7  # runs and noise
    data = encode_png_gray(image)
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert decoded.dtype == np.uint8 and np.array_equal(decoded, image)
    with pytest.raises(ValueError, match="uint8"):
        encode_png_gray(image.astype(np.float32))


def test_atomic_write_gives_the_usual_file_mode(tmp_path):
    """mkstemp creates 0600 files; written outputs must be readable like any other file."""
    import os

    write_json(tmp_path / "x.json", {"a": 1})
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "x.json").stat().st_mode & 0o777 == 0o666 & ~umask
