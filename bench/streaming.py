"""The streaming API and replay: RoadFilter.update from Python (p50, p99, p99.9) and replay's
events per second on one core, on the simulated test-track drive."""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq

from streams import RoadFilter
from streams.replay import replay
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
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "log.parquet"
        pq.write_table(log if not quick else log.slice(0, 4000), path)
        t0 = time.perf_counter()
        n = replay(path, Path(tmp) / "est.parquet", progress=False)
        seconds = time.perf_counter() - t0
    return {"update": timing, "replay_events": n, "replay_events_per_s": n / seconds,
            "targets": {"update_p50_us": 10.0, "update_p99_us": 30.0, "replay_events_per_s": 300_000}}
