import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))

import dbn  # noqa: E402
from dbn.network import CPT, BayesNet, Variable  # noqa: E402
from naive import enumerate_joint  # noqa: E402


@pytest.fixture(scope="session")
def paper_net():
    return dbn.paper_network()


@pytest.fixture(scope="session")
def paper_joint(paper_net):
    """The paper network's joint by brute-force enumeration (1.16 million assignments)."""
    return enumerate_joint(paper_net)


def random_network(rng: np.random.Generator, n_nodes: int = 6, max_card: int = 3,
                   max_parents: int = 2, zeros: bool = True) -> BayesNet:
    """A random DAG with random CPTs; some entries exactly zero when ``zeros``."""
    variables = [Variable(f"X{i}", [f"s{k}" for k in range(rng.integers(2, max_card + 1))])
                 for i in range(n_nodes)]
    cpts = []
    for i, var in enumerate(variables):
        k = int(rng.integers(0, min(i, max_parents) + 1))
        parents = [variables[j] for j in sorted(rng.choice(i, size=k, replace=False))] if k else []
        shape = tuple(p.card for p in parents) + (var.card,)
        table = rng.random(shape) + 0.05
        if zeros:
            table[rng.random(shape) < 0.15] = 0.0
            table[..., 0] += 0.01  # keep every row positive somewhere
        table /= table.sum(axis=-1, keepdims=True)
        cpts.append(CPT(var, tuple(parents), table))
    order = rng.permutation(n_nodes)  # the network must not rely on the given order
    return BayesNet([cpts[i] for i in order])
