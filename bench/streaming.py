"""The streaming API: RoadFilter.update from Python, one event at a time (p50, p99, p99.9),
on the simulated test-track drive."""
from __future__ import annotations

from streams import RoadFilter
from streams.scenarios import simulate_scenario

from .common import time_calls


def run(quick: bool) -> dict:
    log, _ = simulate_scenario("test-track", seed=11)
    rows = list(zip(log.column("t").to_pylist(), log.column("sensor").to_pylist(), log.column("value").to_pylist()))
    f = RoadFilter()
    warm = 1000
    for r in rows[:warm]:
        f.update(*r)
    rest = rows[warm:warm + (2000 if quick else 12000)]
    it = iter(rest)

    def next_update():
        f.update(*next(it))

    timing = time_calls(next_update, [()], repeats=len(rest), warmup=0)
    return {"update": timing, "targets": {"update_p50_us": 8.0, "update_p99_us": 20.0}}
