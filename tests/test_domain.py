"""The paper's model evaluation (section 5) and ``roadbn domain``."""
import csv
import subprocess
import sys

import numpy as np
import pytest

from dbn.domain import evaluate, full_joint
from streams.cli import main


@pytest.fixture(scope="module")
def results(paper_net):
    return {(r.target, r.sensors_label): r for r in evaluate(paper_net)}


def test_all_subsets_and_targets(results):
    subsets = {s for _, s in results}
    assert len(subsets) == 16 and "none" in subsets and "C+T+RCS+FO" in subsets
    assert {t for t, _ in results} == {"R", "W", "mu_max"}
    assert results["mu_max", "RCS"].metric == "wasserstein"
    assert results["W", "C+RCS"].metric == "hellinger"


def test_paper_reference_point_rcs_alone(results):
    # The paper: with both RCS nodes alone the average Hellinger distance for R is 0.635.
    assert results["R", "RCS"].value == pytest.approx(0.635, abs=0.002)


def test_matches_a_literal_average(paper_net, results):
    """Eqs. 7-10 assignment by assignment, with net.query, for the RCS and FO subsets: every positive
    assignment of the full joint counts once, its sensors' values as the evidence."""
    joint = full_joint(paper_net)
    names = list(paper_net.variables)
    positive = np.argwhere(joint > 0)
    n = len(positive)
    for sensors, label in ((("S_RCS1", "S_RCS2"), "RCS"), (("S_FO",), "FO")):
        keys, which = np.unique(positive[:, [names.index(s) for s in sensors]], axis=0, return_inverse=True)
        which = which.ravel()
        posts = [[paper_net.query(t, dict(zip(sensors, map(int, key)))) for key in keys] for t in ("R", "W", "mu_max")]
        for target, post in zip(("R", "W"), posts[:2]):
            post = np.array(post)[which]  # each assignment's posterior
            truth = np.eye(post.shape[1])[positive[:, names.index(target)]]
            h = np.linalg.norm(np.sqrt(truth) - np.sqrt(post), axis=1) / np.sqrt(2)
            assert results[target, label].value == pytest.approx(h.sum() / n, rel=1e-10)
        post_mu = np.array(posts[2])[which]
        truth_mu = np.eye(8)[positive[:, names.index("mu_max")]]
        w_mu = np.abs(np.cumsum(truth_mu, axis=1) - np.cumsum(post_mu, axis=1)).sum()
        assert results["mu_max", label].value == pytest.approx(w_mu / n, rel=1e-10)


def test_cli_writes_the_table(tmp_path, capsys):
    out = tmp_path / "domain.csv"
    assert main(["domain", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "ILLUSTRATIVE" in printed and "C+T+RCS+FO" in printed
    with out.open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["target", "sensors", "metric", "value"]
    assert len(rows) == 48
    rcs = next(r for r in rows if r["target"] == "R" and r["sensors"] == "RCS")
    assert rcs["metric"] == "hellinger" and float(rcs["value"]) == pytest.approx(0.635, abs=0.002)
    assert {r["sensors"] for r in rows} >= {"none", "C+T", "T+RCS+FO"}


def test_cli_plot(tmp_path):
    pytest.importorskip("matplotlib")
    png = tmp_path / "fig5.png"
    assert main(["domain", "--plot", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("args, message", [
    (["--out", "table.txt"], "must end in .csv"),
    (["--out", "/no/such/folder/t.csv"], "does not exist"),
    (["--camera", "/no/such/cm.json"], "does not exist"),
])
def test_cli_bad_arguments(args, message, capsys, tmp_path):
    assert main(["domain", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and err.count("\n") == 1


def test_python_dash_m_streams():
    proc = subprocess.run([sys.executable, "-m", "streams", "domain"], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "RCS" in proc.stdout
