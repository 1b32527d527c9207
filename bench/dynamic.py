"""Dynamic filtering per event on a realistic stream: the compiled batch kernel
next to a plain numpy dense forward filter on the same model, in one run.

The arithmetic of one event is counted from the compiled model: each
transition of a k-state axis reads the whole state (a relaxation costs 3
multiply-adds per entry, a general chain k), an update 2, the marginals 1.
What a core can do with it is measured by plain vectorisable passes over a
state of the same size, right after each timed chunk of the kernel
(``machine_rate``); the arithmetic at their median rate is the physical limit
the kernel's median is compared with.
"""
from __future__ import annotations

import time
import tracemalloc

import numpy as np

import dbn
from dbn import _filter_kernels as K
from dbn._numba import jit
from dbn.dense import DenseFilter

from .common import in_child, summarise
from .dynamic_peers import run_peers
from .streams_mix import event_arrays


def shares(model, times, odometer) -> dict:
    """The share of a stream's events at which each transition does work: every step that moves on,
    and for a ticked transition only the steps that pass one of its ticks."""
    moved = np.concatenate([[False], (np.diff(times) > 0) | (np.diff(odometer) > 0)])
    out = {}
    for v in model.order:
        tick = model.transitions[v].tick
        if tick > 0:
            ticks = np.floor(times / tick)
            out[v] = float(np.mean(np.concatenate([[False], np.diff(ticks) > 0])))
        else:
            out[v] = float(np.mean(moved))
    return out


def multiply_adds(model, share: dict) -> dict:
    """Multiply-adds per event, each transition's weighted by its ``share`` of the events, and the
    sweeps over the state per event (each transition applied, the update, the marginals)."""
    c = model.compiled
    n = model.size
    ops = {}
    for op in range(c.mi[K.I_NOPS]):
        r = c.mi[K.I_OPS] + op * K.OP_W
        v = model.order[op]
        per_step = 3 * n if c.mi[r] == K.OP_RELAX else int(c.mi[r + 1]) * n  # a chain: K per entry
        ops[v] = round(per_step * share[v])
    predict = sum(ops.values())
    return {"state_size": n, "predict": predict, "per_transition": ops, "update": 2 * n, "marginals": n,
            "per_event": predict + 3 * n, "sweeps_per_event": sum(share.values()) + 2.0, "share": share}


@jit
def _passes(y, x, a, b, reps):
    """``reps`` passes of y <- a y + b x over an L1-resident state: 2 multiply-adds per entry."""
    for _ in range(reps):
        for i in range(y.shape[0]):
            y[i] = a * y[i] + b * x[i]


def pass_ns(n: int, reps: int = 20000) -> float:
    """ns per plain vectorisable pass over a state of n doubles (2 multiply-adds per entry), over one block
    of ``reps`` passes (a few ms: long enough to meet the machine's load as the kernel's chunks do, not
    the best of short ones, which would pick its quiet moments)."""
    y, x = np.full(n, 1.0 / n), np.full(n, 1.0 / n)
    _passes(y, x, 0.5, 0.5, 10)
    t0 = time.perf_counter_ns()
    _passes(y, x, 0.5, 0.5, reps)
    return (time.perf_counter_ns() - t0) / reps


def machine_rate(n: int, samples: list[float]) -> dict:
    """What a core does with a state of n doubles, from :func:`pass_ns` samples taken right after each
    timed chunk of the kernel (so that the two share the machine's load): multiply-adds per ns at
    their median."""
    ns = float(np.median(samples))
    return {"multiply_adds_per_ns": 2 * n / ns, "ns_per_pass": ns, "samples": len(samples)}


@jit
def _one_part(mi, mf, state, work, kmat, part, dt, ds, reps):
    """``reps`` times one part of a step: transition ``part`` (>= 0), the update (-1), the marginals (-2).

    A transition's steps pass the tick at t = 1 s, so that a ticked one does its work (with the kernel of
    one tick, cached, as on a stream); the others' steps differ by 1e-9 each time, so that a chain's
    kernels are recomputed, as on an asynchronous stream."""
    b0 = mi[K.I_BELIEF]
    p = state[b0:b0 + mi[K.I_N]]
    out = np.empty(mi[K.I_NOUT])
    soft = np.zeros(1)
    for rep in range(reps):
        if part >= 0:
            f = 1.0 + (rep % 2) * 1e-9
            K.transition(mi, mf, part, p, 1.0 - 0.5 * dt * f, 1.0 + 0.5 * dt * f, ds * f, work, kmat)
        elif part == -1:
            K.update(mi, mf, state, 0, 0, soft, 1.0 + rep * dt, work)
        else:
            K.marginals(mi, mf, state, out, work)


def breakdown(model, share: dict, reps: int = 20000) -> dict:
    """Time of each part of one step (µs, best of 5 runs of ``reps``): each transition, update, marginals,
    with the share of events that do it (``shares``)."""
    c = model.compiled
    f = model.filter()
    f.step(0.0, 0.0, "camera", 0)
    work, kmat, _ = c.buffers()
    parts = {f"transition {v}": (i, share[v]) for i, v in enumerate(model.order)}
    parts.update({"update (camera)": (-1, 1.0), "marginals": (-2, 1.0)})
    out = {}
    for name, (part, part_share) in parts.items():
        _one_part(c.mi, c.mf, f.state, work, kmat, part, 0.01, 0.15, 10)
        best = np.inf
        for _ in range(5):
            t0 = time.perf_counter_ns()
            _one_part(c.mi, c.mf, f.state, work, kmat, part, 0.01, 0.15, reps)
            best = min(best, (time.perf_counter_ns() - t0) / reps / 1e3)
        out[name] = {"us": best, "share": part_share}
    return out


#: Address-space cap of the general engines' processes: pgmpy asks for far more than the machine has.
ENGINE_MEMORY_GB = 10.0


def unrolled_engines(quick: bool) -> dict:
    """pyAgrum on the unrolled network and pgmpy's DBNInference, each in its own capped process."""
    out = {}
    runs = [("run_unrolled", [[2, 4, 8] if quick else [2, 4, 8, 16, 24, 32]], "pyAgrum LazyPropagation (unrolled)")]
    if not quick:  # pgmpy takes a minute to fail
        runs.append(("run_pgmpy", [[2, 4, 8]], "pgmpy DBNInference"))
    for function, args, name in runs:
        got = in_child("bench.dynamic_unrolled", function, args, ENGINE_MEMORY_GB)
        out.update(got if "failed" not in got else {name: {"runs": [{"slices": args[0][0], "seconds": 0.0,
                                                                     "failed": got["failed"]}]}})
    return out


def _median_ns_per_event(fn, n_events: int, repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn()
        samples.append((time.perf_counter_ns() - t0) / n_events)
    return float(np.median(samples))


def variants(quick: bool) -> dict:
    """Kernel time per event and the smoother's time and memory, per model variant, on one stream each."""
    out = {}
    duration = 30.0 if quick else 300.0
    repeats = 1 if quick else 7
    variants_run = (("default", {}),) if quick else (("default", {}),
                                                     ("persistent_friction", {"persistent_friction": True}))
    for name, options in variants_run:
        model = dbn.road_model(**options)
        t, s, c, v = event_arrays(model, duration)
        model.filter().smooth(t[:50], s[:50], c[:50], v[:50])  # compile / load from the cache
        run_ns = _median_ns_per_event(lambda: model.filter().run(t, s, c, v), len(t), repeats)
        whole_ns = _median_ns_per_event(lambda: model.filter().smooth(t, s, c, v), len(t), repeats)
        lag_ns = _median_ns_per_event(lambda: model.filter().smooth(t, s, c, v, lag=5.0), len(t), repeats)
        tracemalloc.start()
        model.filter().smooth(t, s, c, v)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        cc = model.compiled
        rate = len(t) / duration
        hour = rate * 3600
        checkpoints_mb = hour / 1024 * cc.state_size * 8 / 1e6
        out[name] = {
            "state_size": model.size, "events": len(t), "events_per_second": rate,
            "run_us": run_ns / 1e3, "smooth_drive_us": whole_ns / 1e3, "smooth_lag5_us": lag_ns / 1e3,
            "smooth_drive_ratio": whole_ns / run_ns, "smooth_lag5_ratio": lag_ns / run_ns,
            # beyond the rows themselves: the checkpoints (a state every 1,024 events) and one block's beliefs
            "smooth_peak_mb_beyond_rows": (peak - len(t) * cc.n_out * 8) / 1e6,
            "smooth_checkpoints_mb_per_hour": checkpoints_mb,
        }
    return out


def run(quick: bool) -> dict:
    model = dbn.road_model()
    duration = 200.0 if quick else 1000.0
    t, s, c, v = event_arrays(model, duration)
    span_t, span_s = t[-1] + 0.01, s[-1] + 0.15
    warm_repeats = 1 if quick else max(1, int(np.ceil(1e6 / len(t))))
    f = model.filter()
    f.run(t[:10], s[:10], c[:10], v[:10])  # compile / load from the cache
    f = model.filter()
    offset = 0
    for _ in range(warm_repeats):  # steady state: the stream goes on, shifted in time and distance
        f.run(t + offset * span_t, s + offset * span_s, c, v)
        offset += 1
    chunk = 20_000 if quick else 100_000
    samples, readings_only, passes = [], [], []
    for _ in range(5 if quick else 15):
        lo = int(np.random.default_rng(offset).integers(0, max(1, len(t) - chunk)))
        sl = slice(lo, lo + chunk)
        tt, ss = t[sl] + offset * span_t, s[sl] + offset * span_s
        t0 = time.perf_counter_ns()
        f.run(tt, ss, c[sl], v[sl])
        samples.append((time.perf_counter_ns() - t0) / (sl.stop - sl.start))
        passes.append(pass_ns(model.size))
        offset += 1
        # the same events as RoadFilter takes them: a speed sample (channel -1 here) takes no step
        tt, ss, has = t[sl] + offset * span_t, s[sl] + offset * span_s, c[sl] >= 0
        t0 = time.perf_counter_ns()
        f.run(tt[has], ss[has], c[sl][has], v[sl][has])
        readings_only.append((time.perf_counter_ns() - t0) / (sl.stop - sl.start))
        offset += 1
    kernel = summarise(samples)
    kernel["events_before_timing"] = int(warm_repeats * len(t))
    kernel["readings_only"] = {**summarise(readings_only), "steps_per_event": float(np.mean(c >= 0))}

    # the dense numpy filter, on the first events of the same stream
    n_dense = 8 if quick else 30
    names = {i: name for name, i in model.compiled.channel_index.items()}
    dense = DenseFilter(model)
    fast = model.filter()
    dense_ns = []
    worst = 0.0
    for e in range(n_dense):
        ch = names.get(int(c[e]))
        value = int(v[e]) if ch is not None else None
        t0 = time.perf_counter_ns()
        dense.step(float(t[e]), float(s[e]), ch, value)
        want = dense.marginals()
        dense_ns.append(time.perf_counter_ns() - t0)
        fast.step(float(t[e]), float(s[e]), ch, value)
        got = fast.marginals()
        worst = max(worst, max(float(np.abs(got[k] - want[k]).max()) for k in want))
    dense_stats = summarise(dense_ns)
    share = shares(model, t, s)
    arithmetic = multiply_adds(model, share)
    return {
        "model": repr(model),
        "stream": f"{len(t)} events over {duration:.0f} s, reused with shifted times",
        "arithmetic": arithmetic,
        "results": {
            "roadbn batch kernel": {**kernel, "ratio_to_roadbn": 1.0, "max_abs_diff_to_roadbn": 0.0},
            "numpy dense forward filter": {**dense_stats,
                                           "ratio_to_roadbn": dense_stats["median_us"] / kernel["median_us"],
                                           "max_abs_diff_to_roadbn": worst},
        },
        "target_us": 3.0,
        "machine_rate": machine_rate(model.size, passes),
        "breakdown_us": breakdown(model, share, 2000 if quick else 20000),
        "grid_peers": run_peers(model, 100 if quick else 500),
        "grid_peers_continuous": run_peers(dbn.road_model(slow_tick=0.0), 100 if quick else 500),
        "unrolled": unrolled_engines(quick),
        "variants": variants(quick),
    }
