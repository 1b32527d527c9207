"""The same posteriors from pyAgrum, an independent inference engine."""
import numpy as np
import pytest

gum = pytest.importorskip("pyagrum")

from dbn.interop import to_pyagrum  # noqa: E402

SEED = 424242


@pytest.fixture(scope="module")
def agrum_net(paper_net):
    return to_pyagrum(paper_net)


def agrum_posterior(bn, query, evidence):
    ie = gum.LazyPropagation(bn)
    ev = {}
    for name, value in evidence.items():
        ev[name] = int(value) if isinstance(value, (int, np.integer)) else [float(x) for x in value]
    ie.setEvidence(ev)
    ie.makeInference()
    return np.array(ie.posterior(query).toarray())


def test_paper_cpts_survive_the_export(paper_net, agrum_net):
    """Every row of every table, looked up in pyAgrum by the parents' state names."""
    import itertools

    for name, cpt in paper_net.cpts.items():
        for config in itertools.product(*(range(p.card) for p in cpt.parents)):
            where = {p.name: p.states[i] for p, i in zip(cpt.parents, config)}
            row = np.array(agrum_net.cpt(name)[where]).ravel()
            np.testing.assert_array_equal(row, cpt.table[config], err_msg=f"{name} {where}")


def test_posteriors_equal_pyagrum(paper_net, agrum_net):
    rng = np.random.default_rng(SEED)
    names = list(paper_net.variables)
    compared = 0
    for _ in range(300):
        query = str(rng.choice(names))
        others = [n for n in names if n != query]
        chosen = rng.choice(others, size=int(rng.integers(1, 6)), replace=False)
        evidence = {}
        for n in chosen:
            card = paper_net.variables[str(n)].card
            evidence[str(n)] = (rng.random(card) + 0.01) if rng.random() < 0.3 else int(rng.integers(card))
        if paper_net.evidence_probability(evidence) == 0.0:
            continue
        ours = paper_net.query(query, evidence)
        theirs = agrum_posterior(agrum_net, query, evidence)
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-12,
                                   err_msg=f"query {query} evidence {evidence} (seed {SEED})")
        compared += 1
    assert compared > 200
