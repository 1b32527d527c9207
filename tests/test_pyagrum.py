"""The same posteriors from pyAgrum, an independent inference engine."""
import numpy as np
import pytest

gum = pytest.importorskip("pyagrum")

SEED = 424242


def to_agrum(net):
    bn = gum.BayesNet("roadbn")
    for name, var in net.variables.items():
        bn.add(gum.LabelizedVariable(name, name, list(var.states)))
    for name, cpt in net.cpts.items():
        for p in cpt.parents:
            bn.addArc(p.name, name)
    for name, cpt in net.cpts.items():
        bn.cpt(name).fillWith(agrum_order(bn, cpt).ravel().tolist())
    return bn


def agrum_order(bn, cpt):
    """Our table (parents..., child) with its axes in the order of pyAgrum's ``toarray``.

    pyAgrum's first variable (the child) varies fastest in a flat fill, so
    its array has the variables in reverse.
    """
    ours = [p.name for p in cpt.parents] + [cpt.variable.name]
    theirs = list(reversed(bn.cpt(cpt.variable.name).names))
    return cpt.table.transpose([ours.index(v) for v in theirs])


@pytest.fixture(scope="module")
def agrum_net(paper_net):
    return to_agrum(paper_net)


def agrum_posterior(bn, query, evidence):
    ie = gum.LazyPropagation(bn)
    ev = {}
    for name, value in evidence.items():
        ev[name] = int(value) if isinstance(value, (int, np.integer)) else [float(x) for x in value]
    ie.setEvidence(ev)
    ie.makeInference()
    return np.array(ie.posterior(query).toarray())


def test_paper_cpts_survive_the_bridge(paper_net, agrum_net):
    for name, cpt in paper_net.cpts.items():
        table = np.array(agrum_net.cpt(name).toarray())
        np.testing.assert_array_equal(table, agrum_order(agrum_net, cpt))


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
