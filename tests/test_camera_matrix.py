"""Loading a user's camera confusion matrix."""
import json

import numpy as np
import pytest

import dbn

CLASSES = list(dbn.CAMERA_CLASSES)


def test_csv_with_headers_and_counts(tmp_path):
    counts = np.full((7, 7), 2) + np.diag(np.full(7, 86))
    lines = ["," + ",".join(CLASSES)] + [c + "," + ",".join(map(str, r)) for c, r in zip(CLASSES, counts)]
    path = tmp_path / "cm.csv"
    path.write_text("\n".join(lines) + "\n")
    m = dbn.load_confusion_matrix(path, units="counts")
    np.testing.assert_allclose(m, counts / 100.0, rtol=0, atol=1e-15)
    net = dbn.paper_network(camera=m)
    np.testing.assert_allclose(net.cpts["S_C"].table[2, 0], counts[4] / 100.0, rtol=0, atol=1e-15)


def test_json_and_array(tmp_path):
    m = np.full((7, 7), 0.02) + np.diag(np.full(7, 0.86))
    path = tmp_path / "cm.json"
    path.write_text(json.dumps({"units": "probability", "classes": CLASSES, "matrix": m.tolist()}))
    np.testing.assert_array_equal(dbn.load_confusion_matrix(path), m)
    a = dbn.paper_network(camera=m).query("R", {"S_C": "CD"})
    b = dbn.paper_network(camera=path).query("R", {"S_C": "CD"})
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("matrix, units, message", [
    (np.eye(6), "probability", "must be 7x7"),
    (np.eye(7) * 0.9, "probability", r"row AD: sums to 0\.9"),
    (np.eye(7) * 100, "percent", None),
    (-np.eye(7), "counts", "non-negative"),
    (np.eye(7), "parts", "units must be"),
])
def test_bad_matrices(matrix, units, message):
    if message is None:
        np.testing.assert_array_equal(dbn.paper.camera_matrix(matrix, units=units), np.eye(7))
        return
    with pytest.raises(ValueError, match=message):
        dbn.paper.camera_matrix(matrix, units=units)


def test_class_order_and_missing_file(tmp_path):
    path = tmp_path / "cm.json"
    path.write_text(json.dumps({"classes": CLASSES[::-1], "matrix": np.eye(7).tolist()}))
    with pytest.raises(ValueError, match="must be"):
        dbn.load_confusion_matrix(path)
    with pytest.raises(ValueError, match="does not exist"):
        dbn.load_confusion_matrix(tmp_path / "nope.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2,x\n")
    with pytest.raises(ValueError, match="not a number"):
        dbn.load_confusion_matrix(bad)


def test_bad_matrix_files(tmp_path):
    """A folder, a file that is not text and units that are no string are one-line errors; a
    spreadsheet's byte-order mark is read past."""
    (tmp_path / "dir.csv").mkdir()
    with pytest.raises(ValueError, match="is a folder; give a JSON or CSV file"):
        dbn.load_confusion_matrix(tmp_path / "dir.csv")
    (tmp_path / "bin.csv").write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(ValueError, match="not a text file"):
        dbn.load_confusion_matrix(tmp_path / "bin.csv")
    (tmp_path / "units.json").write_text(json.dumps({"units": ["percent"], "matrix": np.eye(7).tolist()}))
    with pytest.raises(ValueError, match="units must be 'probability', 'percent' or 'counts'"):
        dbn.load_confusion_matrix(tmp_path / "units.json")
    (tmp_path / "bom.csv").write_text("\ufeff" + "\n".join(",".join(map(str, r)) for r in np.eye(7)), encoding="utf-8")
    np.testing.assert_array_equal(dbn.load_confusion_matrix(tmp_path / "bom.csv"), np.eye(7))
