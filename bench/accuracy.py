"""Accuracy of filtering and smoothing on simulated drives that no model number was tuned on.

Each scenario is simulated with the held-out seeds, replayed by the filter
(and by the filter without the frames ahead, and the camera alone), by the
fixed-lag smoother (5 s) and by the whole-drive smoother, and scored
by ``streams.evaluation.evaluate`` against its truth, pooled over the seeds.
"""
from __future__ import annotations

import time

import pyarrow as pa

from streams import replay_table
from streams.baseline import CameraOnly
from streams.evaluation import evaluate
from streams.scenarios import simulate_scenario

#: Seeds that tuning never looked at (tuning used 21 and 22).
SEEDS = (11, 12)
SCENARIOS = ("test-track", "winter", "rain", "dropouts")
#: (smoothing, configuration, the estimator) of each method; "without frames ahead": rows that condition
#: only on the evidence applied so far (``filter.frames_ahead = 0``), as before the frames ahead; the
#: camera alone: its label when the vehicle reaches the road it saw, the baseline of the pavement figures.
METHODS = {"filter": (None, None, None),
           "filter without frames ahead": (None, {"filter": {"frames_ahead": 0}}, None),
           "camera alone": (None, None, CameraOnly),
           "smoother, lag 5 s": (5.0, None, None), "smoother, whole drive": ("drive", None, None)}
FIGURES = ("acc_R", "acc_W", "ece_W", "confident_wrong_W", "delay_W_median", "delay_R_median", "coverage_mu90",
           "width_mu90")


#: What a quick run (CI's) says instead: these figures need whole drives, and check no exactness.
QUICK = {"skipped": "not in a quick run: python -m bench --suite accuracy"}


def run(quick: bool) -> dict:
    if quick:
        return QUICK
    out = {}
    for name in SCENARIOS:
        drives = [simulate_scenario(name, seed=seed) for seed in SEEDS]
        log = pa.concat_tables([d[0] for d in drives])
        truth = pa.concat_tables([d[1] for d in drives])
        res = {}
        for method, (smooth, config, baseline) in METHODS.items():
            t0 = time.perf_counter()
            est = replay_table(log, config=config, smooth=smooth, make_filter=baseline)
            seconds = time.perf_counter() - t0
            pooled = evaluate(est, truth).rows()[-1][1]
            res[method] = {**{k: pooled.get(k) for k in FIGURES}, "replay_s": seconds}
        out[name] = res
    return {"seeds": list(SEEDS), "results": out}


def render(doc: dict) -> list[str]:
    if "skipped" in doc:
        return ["## Accuracy: filtering and smoothing", "", doc["skipped"], ""]
    seeds = ", ".join(str(s) for s in doc["seeds"])
    lines = ["## Accuracy: filtering and smoothing", "",
             f"Simulated drives, seeds {seeds}, scored by `roadbn evaluate` on the truth's 10 ms grid and "
             "pooled over the seeds. Delays: the median time after a change of the truth until the arg-max is "
             "right and stays right. `replay_s` is the whole replay, simulation excluded.", "",
             "| scenario | method | Acc(R) | Acc(W) | ECE(W) | confidently wrong (W) | delay W s | delay R s | "
             "mu 90 % coverage | mu 90 % width | replay s |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]

    def f(v, fmt):
        return "n/a" if v is None else format(v, fmt)

    for name, res in doc["results"].items():
        for method, r in res.items():
            lines.append(f"| {name} | {method} | {f(r['acc_R'], '.1%')} | {f(r['acc_W'], '.1%')} | "
                         f"{f(r['ece_W'], '.3f')} | {f(r['confident_wrong_W'], '.1%')} | "
                         f"{f(r['delay_W_median'], '.2f')} | {f(r['delay_R_median'], '.2f')} | "
                         f"{f(r['coverage_mu90'], '.1%')} | {f(r['width_mu90'], '.3f')} | {r['replay_s']:.1f} |")
    return lines + [""]
