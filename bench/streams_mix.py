"""A realistic event schedule of the test-track drive's sensor mix, for the dynamic benchmarks.

Rates: camera 15 Hz, both acoustic sensors 10 Hz, air temperature 1 Hz, the
friction observer 50 Hz during excitation (a fifth of the time, in bursts of
4 s), and the speed stream at 50 Hz (events that only advance the filter).
The vehicle drives at 15 m/s. Readings are drawn from the road model itself.
"""
from __future__ import annotations

import numpy as np

RATES = {"camera": 15.0, "rcs_left": 10.0, "rcs_right": 10.0, "air_temperature": 1.0,
         "friction_observer": 50.0, None: 50.0}
SPEED = 15.0


def schedule(duration: float, rng: np.random.Generator):
    """Event times (sorted) and the channel of each (None: a speed event)."""
    times, names = [], []
    for name, rate in RATES.items():
        t = np.arange(rng.uniform(0, 1.0 / rate), duration, 1.0 / rate)
        t = t + rng.normal(0.0, 0.1 / rate, t.shape)  # jitter of each stream's clock
        if name == "friction_observer":
            t = t[(t % 20.0) < 4.0]
        times.append(t)
        names.extend([name] * t.size)
    times = np.concatenate(times)
    order = np.argsort(times, kind="stable")
    times = np.clip(times[order], 0.0, None)
    names = [names[i] for i in order]
    return times, names


def event_arrays(model, duration: float, seed: int = 1):
    """(times, odometer, channel indices, values) of a realistic stream of ``duration`` seconds."""
    rng = np.random.default_rng(seed)
    times, names = schedule(duration, rng)
    odometer = SPEED * times
    values, _ = model.sample(times, odometer, names, rng)
    index = model.compiled.channel_index
    channels = np.array([index[n] if n is not None else -1 for n in names], dtype=np.int64)
    return times, odometer, channels, values
