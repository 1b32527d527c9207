"""The streaming API: RoadFilter.update from Python, one event at a time (p50, p99, p99.9),
on the simulated test-track drive; and where an update's time goes, by kind of event."""
from __future__ import annotations

import gc
import time

import numpy as np

from streams import RoadFilter
from streams.scenarios import simulate_scenario

from .common import time_calls

WARM = 1000


def _timing(rows, config, n: int, runs: int = 3) -> dict:
    """Per-call times of ``n`` updates after ``WARM`` untimed ones, in ``runs`` runs of a fresh filter each:
    each figure the median of the runs' (the machine is shared: one run's p99 moves by a third)."""
    found = []
    for _ in range(runs):
        f = RoadFilter(config=config)
        for r in rows[:WARM]:
            f.update(*r)
        it = iter(rows[WARM:WARM + n])

        def next_update():
            f.update(*next(it))

        found.append(time_calls(next_update, [()], repeats=n, warmup=0))
    return {k: float(np.median([r[k] for r in found])) if k != "calls" else n for k in found[0]}


def _parts(rows, n: int, runs: int = 3) -> dict:
    """A second run of the same events, with the parts of an update timed around each call: the compiled
    steps (``dbn.ForwardFilter.step``), the belief row given the frames ahead (``marginal_row_ahead``)
    and, within it, the frames' tail computed again (``ahead_tail``); the rest is Python. Per kind of
    event: its share of the events, the p50 and p99 of the whole update, and the means of the parts
    (means add up; the timers add about 0.2 µs a timed call). Each figure is the median of ``runs``
    runs, as in :func:`_timing`."""
    import dbn
    from dbn import _smoother_kernels as S

    spent = {"step": 0, "row": 0, "tail": 0}
    clock = time.perf_counter_ns

    def timed(owner, name, part):
        plain = getattr(owner, name)

        def call(*args, **kwargs):
            t0 = clock()
            try:
                return plain(*args, **kwargs)
            finally:
                spent[part] += clock() - t0
        setattr(owner, name, call)
        return plain

    originals = [(dbn.ForwardFilter, "step", timed(dbn.ForwardFilter, "step", "step")),
                 (dbn.ForwardFilter, "marginal_row_ahead", timed(dbn.ForwardFilter, "marginal_row_ahead", "row")),
                 (S, "ahead_tail", timed(S, "ahead_tail", "tail"))]
    samples = np.empty((runs, n, 4))
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for run in range(runs):
            f = RoadFilter()
            for r in rows[:WARM]:
                f.update(*r)
            for i, r in enumerate(rows[WARM:WARM + n]):
                before = dict(spent)
                t0 = clock()
                f.update(*r)
                samples[run, i] = [clock() - t0] + [spent[k] - before[k] for k in ("step", "row", "tail")]
    finally:
        for owner, name, plain in originals:
            setattr(owner, name, plain)
        if gc_was:
            gc.enable()
    samples /= 1e3
    kinds = np.array([r[1] for r in rows[WARM:WARM + n]])
    out = {}
    for kind in dict.fromkeys(kinds.tolist()):
        s = samples[:, kinds == kind]
        total, step, row, tail = np.moveaxis(s, 2, 0)  # each (runs, events of the kind)
        figures = {"p50_us": np.median(total, 1), "p99_us": np.percentile(total, 99, 1), "mean_us": total.mean(1),
                   "step_us": step.mean(1), "row_us": row.mean(1), "tail_us": tail.mean(1),
                   "tail_share": np.mean(tail > 0, 1), "python_us": (total - step - row).mean(1)}
        out[kind] = {"share": s.shape[1] / n, **{k: float(np.median(v)) for k, v in figures.items()}}
    return out


def run(quick: bool) -> dict:
    """The default filter, and the same without the frames ahead (``filter.frames_ahead = 0``)."""
    log, _ = simulate_scenario("test-track", seed=11)
    rows = list(zip(log.column("t").to_pylist(), log.column("sensor").to_pylist(), log.column("value").to_pylist()))
    n = 2000 if quick else 12000
    return {"update": _timing(rows, None, n), "without_ahead": _timing(rows, {"filter": {"frames_ahead": 0}}, n),
            "parts": _parts(rows, n), "frames_ahead": RoadFilter().frames_ahead,
            "targets": {"update_p50_us": 8.0, "update_p99_us": 20.0}}
