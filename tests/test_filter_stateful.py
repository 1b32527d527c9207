"""A stateful property test of RoadFilter: random sequences of calls, valid and not, with the
invariants checked after every step (hypothesis prints the failing sequence and its seed)."""
import math
import pickle

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule
from naive import same_dynamic

import dbn
from streams import RoadFilter
from streams.filter import apply_event

MODEL = dbn.road_model()

READINGS = {
    "camera": st.one_of(st.integers(0, 6), st.sampled_from(["CW", "S", 9, -1, math.nan])),
    "rcs_left": st.one_of(st.integers(0, 65535), st.sampled_from([70000, math.nan, "wet"])),
    "rcs_right": st.integers(0, 65535),
    "air_temperature": st.one_of(st.floats(-30, 30), st.sampled_from([math.nan, 1e9])),
    "friction_observer": st.one_of(st.floats(0.05, 1.3), st.just(5.0)),
    "speed": st.one_of(st.floats(0, 40), st.sampled_from([-1.0, 1e308, math.inf, True])),
    "lidar": st.just(1.0),
}
SCORES = st.one_of(st.none(), st.lists(st.floats(0.01, 1), min_size=7, max_size=7).map(
    lambda v: (np.array(v) / np.sum(v)).tolist()), st.just([0.5, 0.5]))


class FilterMachine(RuleBasedStateMachine):
    """``one`` takes every event through ``update``; ``many`` takes the same events through
    ``update_many`` in chunks. After every chunk their rows and states must agree exactly."""

    def __init__(self):
        super().__init__()
        self.one = RoadFilter(model=MODEL, reorder_window=0.3)
        self.many = RoadFilter(model=MODEL, reorder_window=0.3)
        self.clock = 0.0
        self.pending = []   # events given to ``one`` but not yet to ``many``
        self.rows = []      # ``one``'s rows of those events

    @rule(sensor=st.sampled_from(sorted(READINGS)), data=st.data(),
          when=st.sampled_from(["next", "same", "late", "beyond"]), step=st.floats(0.001, 0.4))
    def event(self, sensor, data, when, step):
        value = data.draw(READINGS[sensor])
        scores = data.draw(SCORES) if sensor == "camera" else None
        if scores is not None:
            value = math.nan
        if when == "next":
            self.clock += step
        t = {"next": self.clock, "same": self.clock, "late": self.clock - 0.2 * step,
             "beyond": self.clock - 0.3 - step}[when]
        self.pending.append((t, sensor, value, scores))
        self.rows.append(apply_event(self.one, t, sensor, value, scores))

    @rule()
    def chunk(self):
        if not self.pending:
            return
        times, sensors, values, scores = map(list, zip(*self.pending))
        got = self.many.update_many(times, sensors, values, scores)
        for i, want in enumerate(self.rows):
            row = got[i]
            assert row.status == want.status, (i, row.status, want.status)
            assert row.t == want.t or (math.isnan(row.t) and math.isnan(want.t))
            for name in ("R", "W", "T", "P", "mu"):
                np.testing.assert_array_equal(getattr(row, name), getattr(want, name))
        np.testing.assert_array_equal(self.many._filter.state, self.one._filter.state)
        assert same_dynamic(self.many._dyn, self.one._dyn)
        self.pending, self.rows = [], []

    @precondition(lambda self: not self.pending)
    @rule(step=st.floats(0.0, 2.0))
    def predict(self, step):
        self.clock += step
        a, b = self.one.predict(self.clock), self.many.predict(self.clock)
        np.testing.assert_array_equal(a.W, b.W)

    @precondition(lambda self: not self.pending)
    @rule()
    def snapshot_and_restore(self):
        self.one = RoadFilter.restore(pickle.loads(pickle.dumps(self.one.snapshot())))
        self.many = RoadFilter.restore(self.many.snapshot())

    @rule(call=st.sampled_from([
        lambda f: f.update(None, "speed", 1.0), lambda f: f.update("1", "speed", 1.0),
        lambda f: f.update(1.0, "speed", [1.0]), lambda f: f.update_many(1.0, ["speed"], [1.0]),
        lambda f: f.update_many([1.0, 2.0], ["speed"], [1.0, 2.0]),
        lambda f: f.update_bus(1e3, 0.0, [0.0] * 3, [60.0] * 4, 0.0, 0.0, 0.0),
        lambda f: f.predict(math.nan)]))
    def invalid_call(self, call):
        before = self.one.snapshot()
        try:
            call(self.one)
        except ValueError:
            pass
        else:
            raise AssertionError("an invalid call was accepted")
        np.testing.assert_array_equal(self.one._filter.state, before["state"])
        assert same_dynamic(self.one._dyn, before["dynamic"]) and len(self.one._history) == len(before["history"])

    @invariant()
    def belief_is_a_distribution(self):
        for f in (self.one, self.many):
            b = f._filter.belief
            assert np.all(np.isfinite(b)) and np.all(b >= 0) and abs(b.sum() - 1.0) < 1e-9


FilterMachine.TestCase.settings = settings(max_examples=30, stateful_step_count=40, deadline=None,
                                           suppress_health_check=[HealthCheck.too_slow])
TestFilterMachine = FilterMachine.TestCase
