"""Exact static inference against brute-force enumeration of the joint."""
import itertools

import numpy as np
import pytest

from conftest import random_network
from naive import enumerate_joint, posterior

SEED = 20261213


def random_evidence(rng, net, exclude=(), soft_share=0.3, max_items=None):
    names = [n for n in net.variables if n not in exclude]
    k = int(rng.integers(0, (max_items or len(names)) + 1))
    chosen = rng.choice(names, size=k, replace=False) if k else []
    evidence = {}
    for n in chosen:
        card = net.variables[n].card
        if rng.random() < soft_share:
            evidence[str(n)] = rng.random(card) + 0.01
        else:
            evidence[str(n)] = int(rng.integers(card))
    return evidence


def check_query(net, names, joint, query, evidence):
    expected = posterior(names, joint, query, evidence)
    if expected is None:
        with pytest.raises(ValueError, match="probability zero"):
            net.query(query, evidence)
        return False
    got = net.query(query, evidence)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
    return True


def test_paper_network_matches_enumeration(paper_net, paper_joint):
    names, joint = paper_joint
    rng = np.random.default_rng(SEED)
    checked = 0
    for _ in range(400):
        query = str(rng.choice(names))
        evidence = random_evidence(rng, paper_net, exclude=(query,))
        checked += check_query(paper_net, names, joint, query, evidence)
    assert checked > 300, f"only {checked} of 400 evidence sets had probability > 0 (seed {SEED})"


def test_paper_network_full_sensor_evidence(paper_net, paper_joint):
    names, joint = paper_joint
    sensors = ["S_C", "S_T", "S_RCS1", "S_RCS2", "S_FO"]
    rng = np.random.default_rng(SEED + 1)
    checked = 0
    for _ in range(200):
        evidence = {s: int(rng.integers(paper_net.variables[s].card)) for s in sensors}
        for query in ("R", "W", "mu_max", "T", "P"):
            checked += check_query(paper_net, names, joint, query, evidence)
    assert checked > 500, f"only {checked} full-evidence queries had probability > 0"


def test_observed_node_posterior(paper_net, paper_joint):
    names, joint = paper_joint
    check_query(paper_net, names, joint, "S_C", {"S_C": [0.1, 0.5, 0.1, 0.1, 0.1, 0.05, 0.05], "S_RCS1": 2})
    np.testing.assert_allclose(paper_net.query("W", {"W": "wet"}), [0, 1, 0], rtol=0, atol=0)


def test_joint_queries_match_enumeration(paper_net, paper_joint):
    names, joint = paper_joint
    rng = np.random.default_rng(SEED + 2)
    checked = 0
    for _ in range(60):
        k = int(rng.integers(2, 4))
        query = [str(q) for q in rng.choice(names, size=k, replace=False)]
        evidence = random_evidence(rng, paper_net, max_items=4)
        checked += check_query(paper_net, names, joint, query, evidence)
    assert checked > 40


@pytest.mark.parametrize("seed", range(SEED, SEED + 25))
def test_random_networks_match_enumeration(seed):
    rng = np.random.default_rng(seed)
    net = random_network(rng, n_nodes=int(rng.integers(3, 8)))
    names, joint = enumerate_joint(net)
    checked = 0
    for _ in range(30):
        query = str(rng.choice(names))
        evidence = random_evidence(rng, net, exclude=(query,))
        checked += check_query(net, names, joint, query, evidence)
    for _ in range(10):
        query = [str(q) for q in rng.choice(names, size=min(3, len(names)), replace=False)]
        checked += check_query(net, names, joint, query, random_evidence(rng, net))
    assert checked > 10, f"seed {seed}: only {checked} evidence sets had probability > 0"


def test_evidence_probability(paper_net, paper_joint):
    names, joint = paper_joint
    evidence = {"S_C": 1, "S_RCS1": 2, "S_RCS2": 1, "S_T": 0}
    mask = joint
    for n, s in evidence.items():
        mask = np.take(mask, [s], axis=names.index(n))
    assert paper_net.evidence_probability(evidence) == pytest.approx(mask.sum(), rel=1e-12)
    assert paper_net.evidence_probability({}) == 1.0


def test_evidence_by_name_equals_by_index(paper_net):
    by_name = paper_net.query("mu_max", {"S_C": "CW", "S_RCS1": "3", "S_T": "T1", "S_FO": "FO6"})
    by_index = paper_net.query("mu_max", {"S_C": 3, "S_RCS1": 2, "S_T": 0, "S_FO": 5})
    by_pairs = paper_net.query("mu_max", [("S_C", 3), ("S_RCS1", "3"), ("S_T", np.int64(0)), ("S_FO", 5)])
    np.testing.assert_array_equal(by_name, by_index)
    np.testing.assert_array_equal(by_name, by_pairs)


def test_hard_equals_one_hot_soft(paper_net):
    hard = paper_net.query("R", {"S_C": "CbW", "W": "wet"})
    soft = paper_net.query("R", {"S_C": np.eye(7)[5], "W": [0, 1, 0]})
    np.testing.assert_allclose(hard, soft, rtol=0, atol=1e-15)


def test_soft_evidence_of_tiny_entries_is_not_zero_evidence(paper_net):
    """A likelihood only matters up to a factor: entries of 1e-200 (a product of many readings' likelihoods)
    had underflowed into "the evidence has probability zero"."""
    camera, rcs = np.array([0.05, 0.1, 0.05, 0.6, 0.05, 0.1, 0.05]), np.array([1.0, 1.0, 2.0])
    plain = {"S_C": camera, "S_RCS1": rcs, "S_FO": np.linspace(1.0, 2.0, 8)}
    tiny = {k: v * 1e-200 for k, v in plain.items()}
    for query in ("R", "S_C", "S_RCS1", ["R", "W"], ["W", "S_FO"]):
        np.testing.assert_allclose(paper_net.query(query, tiny), paper_net.query(query, plain), rtol=1e-12, atol=0)
    assert paper_net.evidence_probability(tiny) == 0.0   # P(plain) times 1e-600: below every float
    one = paper_net.evidence_probability({"S_C": camera * 1e-200})
    assert one == pytest.approx(paper_net.evidence_probability({"S_C": camera}) * 1e-200, rel=1e-12)
    # evidence of probability zero stays 0 whatever the scales (0 times a product of 1e400 had been nan)
    huge = {"T": 0, "W": "snow", "S_C": camera * 1e200, "S_FO": np.ones(8) * 1e200}   # snow above 5 degC
    assert paper_net.evidence_probability(huge) == 0.0


def test_a_query_takes_any_iterable_of_names(paper_net):
    want = paper_net.query(["R", "W"], {"S_RCS1": 2})
    for names in (np.array(["R", "W"]), {"R": 0, "W": 0}.keys(), (n for n in ("R", "W"))):
        np.testing.assert_array_equal(paper_net.query(names, {"S_RCS1": 2}), want)


def test_query_results_are_fresh_arrays(paper_net):
    a = paper_net.query("W", {"S_RCS1": 2})
    a[:] = -1
    b = paper_net.query("W", {"S_RCS1": 2})
    assert np.all(b >= 0) and b.sum() == pytest.approx(1.0)


def test_pattern_cache_is_bounded(paper_net, paper_joint, monkeypatch):
    names, joint = paper_joint
    engine = paper_net.engine
    monkeypatch.setattr(engine, "MAX_PATTERNS", 5)
    sensors = ["S_C", "S_T", "S_RCS1", "S_RCS2", "S_FO"]
    for r in range(1, 4):
        for combo in itertools.combinations(sensors, r):
            evidence = {n: 0 for n in combo}
            check_query(paper_net, names, joint, "W", evidence)
            assert len(engine._patterns) <= 5
