"""The paper's tables as loaded: printed numbers, errata readings, validation."""
import json

import numpy as np
import pytest

import dbn
from dbn.paper import PAPER_FILE

PRINTED = json.loads(PAPER_FILE.read_text())["cpts"]


def printed(table, row):
    return np.array(PRINTED[table]["rows"][row]) / 100.0


def test_table2_row_T1_is_normalised(paper_net):
    row = np.array(PRINTED["T"]["rows"]["T1"])
    assert row.sum() == pytest.approx(98.0)
    np.testing.assert_allclose(paper_net.cpts["T"].table[0], row / 98.0, rtol=0, atol=1e-15)
    for i, label in enumerate(["T2", "T3", "T4"], start=1):
        np.testing.assert_allclose(paper_net.cpts["T"].table[i], printed("T", label), rtol=0, atol=1e-15)


def test_table4_errata(paper_net):
    mu = paper_net.cpts["mu_max"].table
    asphalt_snow = mu[0, 2]
    assert asphalt_snow[2] == pytest.approx(0.30, abs=1e-15)
    np.testing.assert_allclose(asphalt_snow, [0.07, 0.51, 0.30, 0.09, 0.02, 0.01, 0, 0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(mu[0, 1], np.array([0, 0, 0, 11, 47, 36, 5, 0]) / 99.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(mu[1, 2], printed("mu_max", "concrete/snow"), rtol=0, atol=1e-15)


def test_rows_sum_to_one(paper_net):
    for name, cpt in paper_net.cpts.items():
        np.testing.assert_allclose(cpt.table.sum(axis=-1), 1.0, rtol=0, atol=1e-9, err_msg=name)


def test_paper_numbers_as_printed(paper_net):
    np.testing.assert_allclose(paper_net.cpts["W"].table[1, 2], [0.95, 0.0175, 0.0325], rtol=0, atol=1e-15)
    np.testing.assert_allclose(paper_net.cpts["S_FO"].table[7], printed("S_FO", "mu8"), rtol=0, atol=1e-15)
    rcs = paper_net.cpts["S_RCS1"].table
    np.testing.assert_allclose(rcs[1, 0], [0.175, 0.2625, 0.5625], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(rcs, paper_net.cpts["S_RCS2"].table)
    for name in ("R", "P", "S_T"):
        np.testing.assert_allclose(paper_net.cpts[name].table, 1.0 / paper_net.variables[name].card)


def test_camera_snow_row_for_every_pavement(paper_net):
    cam = paper_net.cpts["S_C"].table
    assert [p.name for p in paper_net.cpts["S_C"].parents] == ["R", "W"]
    np.testing.assert_array_equal(cam[0, 2], cam[1, 2])
    np.testing.assert_array_equal(cam[0, 2], cam[2, 2])
    assert cam[1, 1].argmax() == 3  # wet concrete is read as CW most often


def test_illustrative_camera_is_labelled():
    doc = json.loads((PAPER_FILE.parent / "camera_illustrative.json").read_text())
    assert doc["illustrative"] is True and "not the paper" in doc["label"]
    m = np.array(doc["matrix"]) / 100
    assert np.all(np.diag(m) >= 0.85) and np.all(np.diag(m) <= 0.95)


def write_variant(tmp_path, change):
    doc = json.loads(PAPER_FILE.read_text())
    change(doc)
    path = tmp_path / "net.json"
    path.write_text(json.dumps(doc))
    (tmp_path / "camera_illustrative.json").write_text((PAPER_FILE.parent / "camera_illustrative.json").read_text())
    return path


def test_bad_row_names_table_row_and_sum(tmp_path):
    def change(doc):
        doc["cpts"]["W"]["rows"]["no/T3"] = [95.0, 1.75, 3.0]
    with pytest.raises(ValueError, match=r"table W, row no/T3: sums to 0\.997"):
        dbn.load_network(write_variant(tmp_path, change))


def test_without_errata_table2_fails(tmp_path):
    def change(doc):
        del doc["cpts"]["T"]["errata"]
    with pytest.raises(ValueError, match=r"table T, row T1: sums to 0\.98"):
        dbn.load_network(write_variant(tmp_path, change))


def test_negative_and_missing_rows(tmp_path):
    def negative(doc):
        doc["cpts"]["S_FO"]["rows"]["mu1"][1] = -0.02
        doc["cpts"]["S_FO"]["rows"]["mu1"][0] = 99.72
    with pytest.raises(ValueError, match="table S_FO, row mu1: entries must be non-negative"):
        dbn.load_network(write_variant(tmp_path, negative))

    def missing(doc):
        del doc["cpts"]["mu_max"]["rows"]["cobblestone/wet"]
    with pytest.raises(ValueError, match="table mu_max: row 'cobblestone/wet' is missing"):
        dbn.load_network(write_variant(tmp_path, missing))


def test_cpt_shape_is_checked():
    a = dbn.Variable("A", ["x", "y"])
    b = dbn.Variable("B", ["u", "v", "w"])
    with pytest.raises(ValueError, match=r"table B: shape \(3, 2\) does not match"):
        dbn.CPT(b, (a,), np.ones((3, 2)) / 2)
    with pytest.raises(ValueError, match="directed cycle"):
        dbn.BayesNet([dbn.CPT(a, (b,), np.ones((3, 2)) / 2), dbn.CPT(b, (a,), np.ones((2, 3)) / 3)])
    with pytest.raises(ValueError, match="has two CPTs"):
        dbn.BayesNet([dbn.CPT(a, (), [0.5, 0.5]), dbn.CPT(a, (), [0.5, 0.5])])
    with pytest.raises(ValueError, match="parent 'B' is not a variable"):
        dbn.BayesNet([dbn.CPT(a, (b,), np.ones((3, 2)) / 2)])
