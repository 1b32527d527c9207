"""The streaming API: RoadFilter.update from Python, one event at a time (p50, p99, p99.9),
on the simulated test-track drive."""
from __future__ import annotations

from streams import RoadFilter
from streams.scenarios import simulate_scenario

from .common import time_calls


def _timing(rows, config, n: int) -> dict:
    f = RoadFilter(config=config)
    warm = 1000
    for r in rows[:warm]:
        f.update(*r)
    it = iter(rows[warm:warm + n])

    def next_update():
        f.update(*next(it))

    return time_calls(next_update, [()], repeats=n, warmup=0)


def run(quick: bool) -> dict:
    """The default filter, and the same without the frames ahead (``filter.frames_ahead = 0``)."""
    log, _ = simulate_scenario("test-track", seed=11)
    rows = list(zip(log.column("t").to_pylist(), log.column("sensor").to_pylist(), log.column("value").to_pylist()))
    n = 2000 if quick else 12000
    return {"update": _timing(rows, None, n), "without_ahead": _timing(rows, {"filter": {"frames_ahead": 0}}, n),
            "targets": {"update_p50_us": 8.0, "update_p99_us": 20.0}}
