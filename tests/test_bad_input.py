"""Every bad query input is a ValueError that names what is wrong."""
import numpy as np
import pytest


@pytest.mark.parametrize("query, evidence, message", [
    ("X", {}, "unknown node 'X'"),
    ("R", {"Q": 1}, "unknown node 'Q'"),
    ("R", {"W": "slush"}, "W has no state 'slush'; its states are"),
    ("R", {"W": 3}, "state index 3 is out of range for W"),
    ("R", {"W": -1}, "state index -1 is out of range for W"),
    ("R", {"W": True}, "True is not a state name, an integer index or a likelihood vector"),
    ("R", {"W": 1.0}, "1.0 is not a state name"),
    ("R", {"W": ["a", "b", "c"]}, "is not a state name"),
    ("R", [("W", 0), ("W", 1)], "evidence on node 'W' is given twice"),
    ("R", {"S_C": [0.5, 0.5]}, "needs 7 entries"),
    ("R", {"W": [0.5, -0.1, 0.6]}, "finite and non-negative"),
    ("R", {"W": [0.5, np.nan, 0.6]}, "finite and non-negative"),
    ("R", {"W": [0.0, 0.0, 0.0]}, "all zero"),
    ("R", {"W": [[0.1, 0.2, 0.7]]}, "needs 3 entries"),
    ("R", {"W": "dry", "S_RCS1": "3", "S_RCS2": "3"}, "probability zero"),
    ("S_RCS1", {"W": "dry", "S_RCS1": "3"}, "probability zero"),
    (["R", "R"], {}, "names a variable twice"),
    ([], {}, "at least one variable"),
    (5, {}, "query takes a node's name or a list of names, got 5"),
    (None, {}, "query takes a node's name or a list of names, got None"),
    (["R", "nope"], {}, "unknown node 'nope'"),
    ("R", [("W",)], "not a \\(node, value\\) pair"),
])
def test_bad_queries(paper_net, query, evidence, message):
    with pytest.raises(ValueError, match=message):
        paper_net.query(query, evidence)


def test_failed_query_leaves_engine_usable(paper_net):
    before = paper_net.query("W", {"S_RCS1": "3"})
    with pytest.raises(ValueError):
        paper_net.query("W", {"S_RCS1": "3", "W": "dry"})
    np.testing.assert_array_equal(paper_net.query("W", {"S_RCS1": "3"}), before)
