"""Peers of the dynamic filter, each on the flattened joint of the same model.

They run on a stream on a fixed 10 ms grid (one reading per grid point, the
test-track mix of sensors, 15 m/s), so that the N x N transition of a step
is one of a few matrices, each computed once, and each peer can be exact: on
the default model, a step that passes a tick of the slow clock (one in 50)
has its own matrix; with continuous clocks (``slow_tick = 0``) every step has
the same one. The likelihood of every reading over the N states (with the
model's outlier floor and tempering) is computed once, outside the timing,
and handed to each peer with the matrices and which one each step takes:

* numpy: ``p = (p @ K) * l`` and normalise;
* filterpy ``discrete_bayes``: its ``update`` for the reading; its ``predict``
  is a convolution with a shift-invariant kernel, which cannot express this
  transition, so the prediction is the same matrix product;
* hmmlearn's compiled forward pass (``_hmmc.forward_scaling``) on the
  flattened joint as a homogeneous HMM with per-step likelihoods: one matrix
  for every step, so on the model with continuous clocks only;
* JAX: the same forward pass as one ``jax.jit``-compiled ``lax.scan`` in
  float64 (the algorithm of dynamax's ``hmm_filter``; dynamax itself is not
  a dependency, as it brings a web framework with it), each step's matrix
  picked by ``lax.switch``, compiled before the timing as roadbn's kernel is.

roadbn's batch kernel runs the same stream from the same readings; every
peer's filtered marginals are compared with roadbn's. Each time is the median
of ``REPEATS`` runs of the whole stream, roadbn's (a fresh filter each run)
as every peer's.
"""
from __future__ import annotations

import time

import numpy as np

from dbn.transitions import ticked

from .streams_mix import RATES, SPEED

DT = 0.01
#: Runs of the whole stream per filter; the median is quoted.
REPEATS = 5


def grid_stream(model, events: int, seed: int = 3):
    """(times, odometer, channel names, values) on the grid; channels drawn in the mix's proportions."""
    rng = np.random.default_rng(seed)
    names = list(RATES)
    share = np.array([RATES[n] for n in names])
    picks = rng.choice(len(names), size=events, p=share / share.sum())
    channels = [names[i] for i in picks]
    times = DT * np.arange(events)
    odometer = SPEED * times
    values, _ = model.sample(times, odometer, channels, rng)
    return times, odometer, channels, values


def likelihoods(model, times, odometer, channels, values) -> np.ndarray:
    """Each reading's likelihood over the state, tempered as the filter tempers it."""
    n = model.size
    out = np.ones((len(times), n))
    last = {}
    for e, (t, s, ch) in enumerate(zip(times, odometer, channels)):
        if ch is None:
            continue
        power = 1.0 if ch not in last else model.channels[ch].power(t - last[ch][0], s - last[ch][1])
        out[e] = model.dense_likelihood(ch, int(values[e]), power=power)
        last[ch] = (t, s)
    return out


def step_matrices(model, times, odometer) -> tuple[list, np.ndarray]:
    """The distinct N x N transitions of the stream's steps, and which one each event's step takes (event
    e's from event e - 1; the first event takes none): steps alike but for the ticks of the slow clock
    that they pass have the same matrix."""
    ticks = sorted({tr.tick for tr in model.transitions.values() if tr.tick > 0})
    matrices, which, seen = [], np.zeros(len(times), np.int64), {}
    for e in range(1, len(times)):
        t0, t1 = times[e - 1], times[e]
        key = tuple(ticked(k, t0, t1) for k in ticks)
        if key not in seen:
            seen[key] = len(matrices)
            matrices.append(np.ascontiguousarray(model.dense_transition(DT, SPEED * DT, at=(t0, t1))))
        which[e] = seen[key]
    return matrices, which


class Unsupported(Exception):
    """A peer that cannot express the stream's model."""


def _marginals(model, joints: np.ndarray) -> np.ndarray:
    """Per event, the marginals of the persistent variables, side by side."""
    return np.array([np.concatenate([model.marginal(v, p) for v in model.persistent]) for p in joints])


def _numpy(prior, kmats, which, lik):
    joints = np.empty_like(lik)
    p = prior
    for e in range(lik.shape[0]):
        p = (p @ kmats[which[e]] if e else p) * lik[e]
        p = p / p.sum()
        joints[e] = p
    return joints


def _filterpy(prior, kmats, which, lik):
    from filterpy.discrete_bayes import update

    joints = np.empty_like(lik)
    p = prior
    for e in range(lik.shape[0]):
        p = update(lik[e], p @ kmats[which[e]] if e else p)
        joints[e] = p
    return joints


def _hmmlearn(prior, kmats, which, lik):
    from hmmlearn import _hmmc

    if len(kmats) > 1:
        raise Unsupported("a homogeneous HMM: one matrix for every step, not one for a step past a tick")
    _, fwd, _ = _hmmc.forward_scaling(prior, kmats[0], lik)
    return fwd  # scaled forward variables: the filtered joint at each step


_JAX: dict = {}


def _jax_forward():
    """The jit-compiled forward pass and jax.numpy, made once (JAX in float64)."""
    if not _JAX:
        import jax

        jax.config.update("jax_enable_x64", True)
        import jax.numpy as jnp

        def forward(prior, kmats, which, lik):
            branches = [lambda p, k=k: p @ k for k in kmats]

            def step(p, reading):
                l, w = reading
                q = jax.lax.switch(w, branches, p) * l
                q = q / q.sum()
                return q, q

            first = prior * lik[0]
            first = first / first.sum()
            _, rest = jax.lax.scan(step, first, (lik[1:], which[1:]))
            return jnp.concatenate([first[None], rest])

        _JAX.update(forward=jax.jit(forward), jnp=jnp)
    return _JAX["forward"], _JAX["jnp"]


def _jax(prior, kmats, which, lik):
    forward, jnp = _jax_forward()
    return np.asarray(forward(jnp.asarray(prior), tuple(jnp.asarray(k) for k in kmats), jnp.asarray(which),
                              jnp.asarray(lik)).block_until_ready())


_jax.warm = _jax   # a first call with the same shapes compiles it, outside the timing


PEERS = {"numpy p @ K on the joint": _numpy, "filterpy discrete_bayes": _filterpy,
         "hmmlearn forward pass": _hmmlearn, "JAX jit forward pass (lax.scan)": _jax}


def _median_us(run, events: int) -> tuple[float, object]:
    """The median over ``REPEATS`` calls of ``run()`` in µs per event, and the last call's result."""
    samples = []
    for _ in range(REPEATS):
        t0 = time.perf_counter_ns()
        result = run()
        samples.append((time.perf_counter_ns() - t0) / events / 1e3)
    return float(np.median(samples)), result


def run_peers(model, events: int) -> dict:
    """Time per event of roadbn and of each peer on one grid stream, and their disagreement."""
    times, odo, channels, values = grid_stream(model, events)
    lik = likelihoods(model, times, odo, channels, values)
    kmats, which = step_matrices(model, times, odo)
    prior = model.prior()
    index = model.compiled.channel_index
    ch_idx = np.array([index[c] if c is not None else -1 for c in channels], dtype=np.int64)
    model.filter().run(times[:5], odo[:5], ch_idx[:5], values[:5])  # compiled before timing
    roadbn_us, (out, _, _) = _median_us(lambda: model.filter().run(times, odo, ch_idx, values), events)
    sl = model.compiled.out_slices
    ours = np.concatenate([out[:, sl[v]] for v in model.persistent], axis=1)
    results = {}
    for name, peer in PEERS.items():
        try:
            if hasattr(peer, "warm"):
                peer.warm(prior, kmats, which, lik)
            us, joints = _median_us(lambda: peer(prior, kmats, which, lik), events)
        except ImportError as err:
            results[name] = {"missing": f"not installed ({err})"}
            continue
        except Unsupported as err:
            results[name] = {"missing": f"cannot: {err}"}
            continue
        results[name] = {"us_per_event": us, "ratio_to_roadbn": us / roadbn_us,
                         "max_abs_diff_to_roadbn": float(np.abs(_marginals(model, joints) - ours).max())}
    return {"stream": f"{events} events on a {DT * 1e3:.0f} ms grid, one reading per grid point",
            "model": repr(model), "matrices": len(kmats), "repeats": REPEATS, "roadbn_us_per_event": roadbn_us, "results": results}
