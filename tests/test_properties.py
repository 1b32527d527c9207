"""Property tests: posteriors are distributions; a Markov blanket screens a node off."""
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import dbn

NET = dbn.paper_network()
NAMES = list(NET.variables)


@st.composite
def evidence_sets(draw, exclude=()):
    names = draw(st.lists(st.sampled_from([n for n in NAMES if n not in exclude]), unique=True, max_size=6))
    evidence = {}
    for n in names:
        card = NET.variables[n].card
        if draw(st.booleans()):
            evidence[n] = draw(st.integers(0, card - 1))
        else:
            evidence[n] = draw(st.lists(st.floats(0.01, 1.0), min_size=card, max_size=card))
    return evidence


@settings(max_examples=300, deadline=None)
@given(query=st.sampled_from(NAMES), data=st.data())
def test_posterior_is_a_distribution(query, data):
    evidence = data.draw(evidence_sets(exclude=(query,)))
    if NET.evidence_probability(evidence) == 0.0:
        return
    post = NET.query(query, evidence)
    assert post.shape == (NET.variables[query].card,)
    assert np.all(post >= 0)
    assert abs(post.sum() - 1.0) < 1e-12


@settings(max_examples=200, deadline=None)
@given(node=st.sampled_from(NAMES), data=st.data())
def test_markov_blanket_screens_off(node, data):
    blanket = NET.markov_blanket(node)
    blanket_ev = {b: data.draw(st.integers(0, NET.variables[b].card - 1)) for b in blanket}
    if NET.evidence_probability(blanket_ev) == 0.0:
        return
    others = [n for n in NAMES if n != node and n not in blanket]
    extra = data.draw(st.lists(st.sampled_from(others), unique=True, min_size=1)) if others else []
    more_ev = dict(blanket_ev)
    for n in extra:
        more_ev[n] = data.draw(st.integers(0, NET.variables[n].card - 1))
    if NET.evidence_probability(more_ev) == 0.0:
        return
    np.testing.assert_allclose(NET.query(node, more_ev), NET.query(node, blanket_ev), rtol=0, atol=1e-12)


def test_markov_blankets_of_the_paper_network():
    assert set(NET.markov_blanket("W")) == {"P", "T", "R", "mu_max", "S_C", "S_RCS1", "S_RCS2"}
    assert set(NET.markov_blanket("mu_max")) == {"R", "W", "S_FO"}
    assert set(NET.markov_blanket("S_T")) == {"T"}
