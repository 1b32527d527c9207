"""The two-slice network and its compiled forward filter."""
import functools
import itertools
import math

import numpy as np
import pytest
import scipy.linalg

import dbn
from dbn import _filter_kernels as K
from dbn.dense import DenseFilter
from dbn.dynamic import Channel, DynamicNetwork
from dbn.network import CPT, BayesNet, Variable
from dbn.road import quantile_rows
from dbn.transitions import CTMC, BirthDeath, Relaxation, ticked

SEED = 31337
ROAD_CHANNELS = {"camera": 7, "rcs_left": 3, "rcs_right": 3, "air_temperature": 4, "friction_observer": 8}


def random_stream(rng, model, n, soft_share=0.3, same_instant=0.2):
    """Events with increasing time and odometer; some share an instant, some only advance."""
    t = s = 0.0
    events = []
    names = list(model.channels)
    for _ in range(n):
        if rng.random() > same_instant:
            t += float(rng.exponential(0.5))
            s += float(rng.exponential(5.0)) if rng.random() < 0.8 else 0.0
        if rng.random() < 0.1:
            events.append((t, s, None, None, None))
            continue
        ch = str(rng.choice(names))
        k = model.slice.variables[model.channels[ch].node].card
        if rng.random() < soft_share:
            events.append((t, s, ch, None, rng.random(k) + 0.01))
        else:
            events.append((t, s, ch, int(rng.integers(k)), None))
    return events


def assert_same(fast, dense, context):
    got, want = fast.marginals(), dense.marginals()
    for v in want:
        np.testing.assert_allclose(got[v], want[v], rtol=0, atol=1e-12, err_msg=f"{v} {context}")
    np.testing.assert_allclose(fast.belief, dense.p, rtol=0, atol=1e-12, err_msg=context)


@pytest.mark.parametrize("options, n_streams, length", [
    (dict(rcs_lag=False, camera_mode=False), 6, 60),
    (dict(rcs_lag=True, camera_mode=False, outlier=0.05), 4, 40),
    (dict(rcs_lag=False, camera_mode=True, tempering=False), 4, 40),
    (dict(), 1, 30),
    (dict(rcs_lag=False, camera_mode=False, persistent_friction=True), 1, 20),
])
def test_compiled_filter_equals_dense_filter(options, n_streams, length):
    model = dbn.road_model(**options)
    for k in range(n_streams):
        rng = np.random.default_rng(SEED + k)
        fast, dense = model.filter(), DenseFilter(model)
        for i, (t, s, ch, value, scores) in enumerate(random_stream(rng, model, length)):
            assert fast.step(t, s, ch, value, scores) == K.OK
            dense.step(t, s, ch, value, scores)
            assert fast.log_evidence == pytest.approx(dense.log_evidence, abs=1e-12)
            assert_same(fast, dense, f"stream {k} (seed {SEED + k}) event {i}: {ch} {value}")


def test_batch_kernel_equals_single_steps():
    model = dbn.road_model()
    rng = np.random.default_rng(SEED)
    events = random_stream(rng, model, 300)
    single = model.filter()
    rows = []
    for t, s, ch, value, scores in events:
        single.step(t, s, ch, value, scores)
        m = single.marginals()
        rows.append(np.concatenate([m[v] for v in model.variables]))
    index = model.compiled.channel_index
    soft = np.array([np.pad(sc, (0, 8 - len(sc))) for *_, sc in events if sc is not None])
    soft_rows = np.cumsum([sc is not None for *_, sc in events]) - 1
    soft_rows = np.where([sc is not None for *_, sc in events], soft_rows, -1)
    batch = model.filter()
    out, logev, status = batch.run([e[0] for e in events], [e[1] for e in events],
                                   [index[e[2]] if e[2] else -1 for e in events],
                                   [e[3] if e[3] is not None else -1 for e in events], soft, soft_rows)
    assert np.all(status == K.OK)
    np.testing.assert_array_equal(out, np.array(rows))
    np.testing.assert_array_equal(batch.state, single.state)
    # marginals after some events only: the same rows there, NaN elsewhere, the same state and log-evidence
    want = rng.random(len(events)) < 0.5
    some = model.filter()
    part, logev_part, _ = some.run([e[0] for e in events], [e[1] for e in events],
                                   [index[e[2]] if e[2] else -1 for e in events],
                                   [e[3] if e[3] is not None else -1 for e in events], soft, soft_rows, want=want)
    np.testing.assert_array_equal(part[want], out[want])
    assert np.all(np.isnan(part[~want]))
    np.testing.assert_array_equal(logev_part, logev)
    np.testing.assert_array_equal(some.state, single.state)


# -- brute force over every state path of a small model ---------------------

def small_model(outlier=0.1, decorrelation=0.0, c_transition=None):
    a = Variable("A", ["a0", "a1"])
    b = Variable("B", ["b0", "b1", "b2"])
    c = Variable("C", ["c0", "c1"])
    x = Variable("X", ["x0", "x1"])
    e1 = Variable("E1", ["u", "v", "w"])
    e2 = Variable("E2", ["lo", "hi"])
    rng = np.random.default_rng(5)

    def rows(*shape):
        t = rng.random(shape) + 0.1
        return t / t.sum(axis=-1, keepdims=True)

    net = BayesNet([CPT(a, (), [0.3, 0.7]), CPT(b, (), [0.2, 0.5, 0.3]), CPT(c, (a, b), rows(2, 3, 2)),
                    CPT(x, (c,), [[0.9, 0.1], [0.2, 0.8]]), CPT(e1, (a, c), rows(2, 2, 3)),
                    CPT(e2, (x,), [[0.85, 0.15], [0.3, 0.7]])])
    transitions = {
        "A": CTMC(np.array([[-0.3, 0.3], [0.5, -0.5]])),
        # not reversible: complex eigenvalues
        "B": CTMC(np.array([[-1.0, 0.9, 0.1], [0.1, -1.0, 0.9], [0.9, 0.1, -1.0]]), clock="distance"),
        "C": c_transition or Relaxation(tau=2.0, length=3.0),
    }
    channels = [Channel("e1", "E1", outlier, decorrelation), Channel("e2", "E2", outlier, 0.0, 2 * decorrelation),
                Channel("direct", "B", outlier, decorrelation, decorrelation)]
    return DynamicNetwork(net, transitions, channels)


def brute_force(model, events, smoothed=False):
    """Filtered marginals and total log-evidence by enumerating every path of states and transients.

    With ``smoothed``: every event's marginals given every event, the transient X's included.
    """
    net = model.slice
    names = list(model.persistent)
    states = list(itertools.product(*(range(net.variables[v].card) for v in names)))
    slices = []  # ((t0, t1), ds, [events])
    last_t = last_s = None
    for ev in events:
        t, s = ev[0], ev[1]
        if last_t is None or t > last_t or s > last_s:
            slices.append(((t, t) if last_t is None else (last_t, t), 0.0 if last_s is None else s - last_s, []))
            last_t, last_s = t, s
        slices[-1][2].append(ev)

    def prior(x):
        st = dict(zip(names, x))
        return math.prod(net.cpts[v].table[tuple(st[p.name] for p in net.cpts[v].parents) + (st[v],)]
                         for v in names)

    @functools.cache
    def matrix(v, dt, ds, parents):
        """Variable v's transition matrix over (dt, ds), its parents at the states ``parents`` (new slice)."""
        tr = model.transitions[v]
        if isinstance(tr, CTMC):
            return scipy.linalg.expm(tr.generator * (dt if tr.clock == "time" else ds))
        return tr.matrix(dt, ds, net.cpts[v].table[parents])

    def kernel(x_old, x_new, at, ds):
        old, new = dict(zip(names, x_old)), dict(zip(names, x_new))
        p = 1.0
        for v in model.order:
            parents = tuple(new[q.name] for q in net.cpts[v].parents)
            p *= matrix(v, ticked(model.transitions[v].tick, *at), ds, parents)[old[v], new[v]]
        return p

    last_seen = {}
    powers = []
    for ev in events:
        ch = model.channels[ev[2]]
        if ev[2] in last_seen and (ch.decorrelation > 0 or ch.decorrelation_length > 0):
            (t0, s0), h = last_seen[ev[2]], 0.0
            if ch.decorrelation > 0:
                h += (ev[0] - t0) / ch.decorrelation
            if ch.decorrelation_length > 0:
                h += (ev[1] - s0) / ch.decorrelation_length
            powers.append(1.0 - math.exp(-h))
        else:
            powers.append(1.0)
        last_seen[ev[2]] = (ev[0], ev[1])

    def slice_factor(x, evs, powers_here, values_of_x=(0, 1)):
        """P(readings of one slice | state x), summing the transient X over ``values_of_x``."""
        st = dict(zip(names, x))
        total = 0.0
        for xv in values_of_x:
            w = net.cpts["X"].table[st["C"], xv]
            for (t, s, chn, value, scores), pw in zip(evs, powers_here):
                ch = model.channels[chn]
                node = ch.node
                var = net.variables[node]
                # a likelihood vector counts at the filter's scale: its largest entry is 1
                lam = np.eye(var.card)[value] if scores is None else np.asarray(scores) / np.max(scores)
                if node == "B":
                    probs = np.eye(var.card)[st["B"]]
                elif node == "E1":
                    probs = net.cpts["E1"].table[st["A"], st["C"]]
                else:
                    probs = net.cpts["E2"].table[xv]
                w *= ((1 - ch.outlier) * probs @ lam + ch.outlier * lam.mean()) ** pw
            total += w
        return total

    if smoothed:
        used = [(dt, ds, evs, powers[sum(len(e) for *_, e in slices[:j]):][:len(evs)])
                for j, (dt, ds, evs) in enumerate(slices)]
        marg = [{v: np.zeros(net.variables[v].card) for v in names + ["X"]} for _ in used]
        for path in itertools.product(states, repeat=len(used)):
            w = prior(path[0])
            for j, (dt, ds, evs, pws) in enumerate(used):
                if j > 0:
                    w *= kernel(path[j - 1], path[j], dt, ds)
                w *= slice_factor(path[j], evs, pws)
            for j, (dt, ds, evs, pws) in enumerate(used):
                for v, xv in zip(names, path[j]):
                    marg[j][v][xv] += w
                whole = slice_factor(path[j], evs, pws)
                for xv in range(2):  # X given the path: its share of the slice's factor
                    marg[j]["X"][xv] += w * slice_factor(path[j], evs, pws, (xv,)) / whole
        out = []
        for j, (*_, evs) in enumerate(slices):
            out.extend([{v: m / m.sum() for v, m in marg[j].items()}] * len(evs))
        return out

    results = []
    for n_ev in range(1, len(events) + 1):
        # the slices touched by the first n_ev events, with their events
        used, count = [], 0
        for dt, ds, evs in slices:
            if count >= n_ev:
                break
            take = evs[:n_ev - count]
            used.append((dt, ds, take, powers[count:count + len(take)]))
            count += len(take)
        joint = {}
        for path in itertools.product(states, repeat=len(used)):
            w = prior(path[0])
            for j, (dt, ds, evs, pws) in enumerate(used):
                if j > 0:
                    w *= kernel(path[j - 1], path[j], dt, ds)
                w *= slice_factor(path[j], evs, pws)
            joint[path[-1]] = joint.get(path[-1], 0.0) + w
        z = sum(joint.values())
        marg = {v: np.zeros(net.variables[v].card) for v in names}
        for x, w in joint.items():
            for v, xv in zip(names, x):
                marg[v][xv] += w / z
        results.append((marg, math.log(z)))
    return results


def small_events(model, rng, n, move=0.7):
    """``n`` events on the small model (a share ``move`` of them moving on), hard and soft readings,
    cut to at most 3 slices so that the enumeration stays small."""
    events = []
    t = s = 0.0
    for i in range(n):
        if i and rng.random() < move:
            t += float(rng.exponential(1.0))
            s += float(rng.exponential(1.0))
        ch = str(rng.choice(["e1", "e2", "direct"]))
        k = model.slice.variables[model.channels[ch].node].card
        events.append((t, s, ch, int(rng.integers(k)), None) if rng.random() < 0.6
                      else (t, s, ch, None, rng.random(k) + 0.05))
    while len({(e[0], e[1]) for e in events}) > 3:
        events.pop()
    return events


@pytest.mark.parametrize("seed, decorrelation, c_transition", [
    (1, 0.0, None), (2, 0.0, None), (3, 0.8, None), (4, 0.8, None),
    (5, 0.0, BirthDeath(tau=1.5)), (6, 0.8, BirthDeath(tau=0.7, clock="distance")),
    (7, 0.8, BirthDeath(tau=1.5, tick=0.7)), (8, 0.0, Relaxation(tau=2.0, length=3.0, tick=1.3)),
])
def test_filter_equals_brute_force_over_paths(seed, decorrelation, c_transition):
    model = small_model(decorrelation=decorrelation, c_transition=c_transition)
    events = small_events(model, np.random.default_rng(SEED + seed), 5)
    expected = brute_force(model, events)
    f = model.filter()
    total = 0.0
    for (t, s, ch, value, scores), (marg, log_z) in zip(events, expected):
        assert f.step(t, s, ch, value, scores) == K.OK
        total += f.log_evidence
        got = f.marginals()
        for v in marg:
            np.testing.assert_allclose(got[v], marg[v], rtol=0, atol=1e-12, err_msg=f"{v} seed {seed}")
        assert total == pytest.approx(log_z, abs=1e-11)


def dense_ahead(model, filt, due, tau, values, scores):
    """The belief of ``filt`` given also camera readings due at later slices, on the dense views: the
    N x N transitions and the readings' likelihoods over the whole state, last reading first."""
    index = model.compiled.channel_index
    c, nch = index["camera"], len(index)
    t_now, s_now = filt.time, filt.odometer
    times = [max(x, t_now) for x in tau]
    beta = np.ones(model.size)
    for j in range(len(due) - 1, -1, -1):
        pt, ps = (times[j - 1], due[j - 1]) if j else (filt.state[K.S_CH + c], filt.state[K.S_CH + nch + c])
        power = 1.0 if math.isnan(pt) else model.channels["camera"].power(times[j] - pt, due[j] - ps)
        beta = beta * model.dense_likelihood("camera", None if values[j] < 0 else int(values[j]),
                                             scores=scores[j] if values[j] < 0 else None, power=power)
        a_t, a_s = (times[j - 1], due[j - 1]) if j else (t_now, s_now)
        beta = model.dense_transition(times[j] - a_t, due[j] - a_s, at=(a_t, times[j])) @ beta
    post = filt.belief * beta
    return post / post.sum()


@pytest.mark.parametrize("options, speed", [(dict(), 12.0), (dict(), 2.0), (dict(), 0.0),
                                            (dict(camera_mode=False, persistent_friction=True), 12.0)])
def test_readings_ahead_equal_the_dense_model(options, speed):
    """The belief given also camera frames that fall due later (the road ahead), computed on the part of
    the model that carries them, equals the dense model's over the whole state: hard and soft frames,
    two at one slice, one whose time the filter has passed, at 12 m/s, at 2 m/s (their times cross
    ticks of the slow clock) and at a standstill (all at the filter's time); the filter's own state does
    not change; so does the smoother's message of them."""
    model = dbn.road_model(**options)
    rng = np.random.default_rng(SEED)
    filt = model.filter()
    for t, s, ch, value, scores in random_stream(rng, model, 25):
        filt.step(t, s, ch, value, scores)
    ahead = model.ahead("camera")
    assert set(ahead.variables) <= set(model.persistent) and ahead.model.size < model.size
    s_now, t_now = filt.odometer, filt.time
    due = s_now + np.array([0.4, 1.5, 1.5, 3.0, 6.3])
    tau = t_now - 0.05 + (due - s_now + 0.4) / speed if speed > 0 else np.full(5, t_now - 1.0)
    values = np.array([2, -1, 5, 0, 3])
    scores = [None, rng.random(7) + 0.05, None, None, None]
    soft = np.zeros((2, model.compiled.kmax_obs))
    soft[1, :7] = scores[1] / scores[1].max()
    rows = np.array([-1, 1, -1, -1, -1])
    before = filt.state.copy()
    got = filt.marginal_row_ahead("camera", due, tau, values, soft, rows)
    np.testing.assert_array_equal(filt.state, before)
    want = dense_ahead(model, filt, due, tau, values, scores)
    for v, sl in model.compiled.out_slices.items():
        np.testing.assert_allclose(got[sl], model.marginal(v, want), rtol=0, atol=1e-12, err_msg=v)
    beta = filt.message_ahead("camera", due, tau, values, soft, rows)
    weighed = filt.belief * beta
    np.testing.assert_allclose(weighed / weighed.sum(), want, rtol=0, atol=1e-12)
    # what the frames change: the pavement and weather (and the camera mode), not the filter's evidence
    assert np.abs(got - filt.marginal_row()).max() > 1e-3
    with pytest.raises(ValueError, match="reading 1 is not fit"):
        filt.marginal_row_ahead("camera", due[::-1].copy(), tau, values, soft, rows)



def test_a_message_ahead_of_any_scale_weighs_the_belief_alike():
    """The weighed belief's marginals do not depend on the message's scale, down to a message that the
    belief barely meets (normalised before its marginals, below ``TINY``); a message that it cannot meet
    leaves the filter's own marginals."""
    from dbn import _smoother_kernels as S

    model = dbn.road_model()
    rng = np.random.default_rng(SEED)
    filt = model.filter()
    for t, s, ch, value, scores in random_stream(rng, model, 25):
        filt.step(t, s, ch, value, scores)
    ahead, _, _, _, temp = filt._ahead_buffers("camera")
    beta = rng.random(ahead.model.size) + 0.01
    c = model.compiled

    def weighed(b):
        out = np.empty(c.n_out)
        S.weigh(c.mi, c.mf, filt.state, b, ahead.code, ahead.run, out, temp, filt._work)
        return out

    want = weighed(beta)
    post = filt.belief * beta[ahead.code]
    for v, sl in c.out_slices.items():
        np.testing.assert_allclose(want[sl], model.marginal(v, post / post.sum()), rtol=0, atol=1e-13, err_msg=v)
    # the last two: a subnormal message, as exact as its own digits are (some 11 and 3)
    for scale, atol in ((1e-120, 1e-13), (1e-260, 1e-13), (1e-300, 1e-13), (1e-310, 1e-9), (1e-320, 1e-2)):
        np.testing.assert_allclose(weighed(beta * scale), want, rtol=0, atol=atol, err_msg=scale)
    # a belief that is zero on half the ahead model's states, and a message whose largest entries fall
    # there, the rest subnormal
    b0 = c.mi[K.I_BELIEF]
    p = filt.state[b0:b0 + model.size]
    p[ahead.code % 2 == 0] = 0.0
    p /= p.sum()
    odd = np.where(np.arange(len(beta)) % 2 == 0, 1.0, beta * 1e-315)
    post = filt.belief * odd[ahead.code]
    got = weighed(odd)
    assert np.all(np.isfinite(got))
    for v, sl in c.out_slices.items():
        np.testing.assert_allclose(got[sl], model.marginal(v, post / post.sum()), rtol=0, atol=1e-6, err_msg=v)
    np.testing.assert_allclose(weighed(np.zeros_like(beta)), filt.marginal_row(), rtol=0, atol=0)


@pytest.mark.parametrize("taken", ["anytime", "before"])
def test_batch_kernel_with_readings_ahead_equals_single_rows(taken):
    """``run`` with readings waiting after each event (the tail of their message kept from event to event
    while it stands): every row as ``marginal_row_ahead`` gives it after that event, and the filter's
    state as without them; readings due at any time, or all at times before the events that wait for
    them (the frames of a vehicle that stopped before the road they show: their tail stands until a new
    one comes)."""
    model = dbn.road_model()
    rng = np.random.default_rng(SEED + 5)
    events = [e for e in random_stream(rng, model, 160, soft_share=0.0) if e[2] != "camera"]
    index = model.compiled.channel_index
    n = len(events)
    times, odo = np.array([e[0] for e in events]), np.array([e[1] for e in events])
    queue = np.sort(odo.max() * rng.random(60)) + 1.0
    tau = np.sort(times.max() * rng.random(60)) + 0.5 if taken == "anytime" else np.sort(rng.random(60)) * times[0]
    q_values = rng.integers(0, 7, 60)
    q_rows = np.full(60, -1)
    lo = np.searchsorted(queue, odo, side="right")
    hi = np.minimum(lo + np.repeat(rng.integers(0, 6, n // 4 + 1), 4)[:n], 60)  # the same readings for a while
    single, keyed = model.filter(), model.filter()
    rows = []
    for e, (t, s, ch, value, _) in enumerate(events):
        single.step(t, s, ch, value)
        keyed.step(t, s, ch, value)
        readings = ("camera", queue[lo[e]:hi[e]], tau[lo[e]:hi[e]], q_values[lo[e]:hi[e]], np.zeros((1, 8)),
                    q_rows[lo[e]:hi[e]])
        rows.append(single.marginal_row_ahead(*readings))
        # the streaming API's way: the tail kept from call to call while it stands
        np.testing.assert_array_equal(keyed.marginal_row_ahead(*readings, key=(queue, lo[e], hi[e])), rows[-1])
    batch = model.filter()
    out, _, status = batch.run(times, odo, [index[e[2]] if e[2] else -1 for e in events],
                               [e[3] if e[3] is not None else -1 for e in events],
                               ahead=("camera", queue, tau, q_values, q_rows, lo, hi))
    assert np.all(status == K.OK)
    np.testing.assert_array_equal(out, np.array(rows))
    np.testing.assert_array_equal(batch.state, single.state)


def test_a_kept_tail_ahead_is_not_used_for_a_state_put_back_to_an_earlier_time():
    # as RoadFilter does for a late event: the rows kept from a later time sat at slices clamped to it
    model = dbn.road_model()
    f = model.filter()
    for k in range(10):
        f.step(0.1 * k, 1.3 * k, "rcs_left", k % 3)
    saved = f.state.copy()
    for k in range(10, 16):
        f.step(0.1 * k, 1.3 * k, "rcs_left", k % 3)
    owner = np.arange(3)
    readings = ("camera", np.array([22.0, 23.0, 24.5]), np.array([1.2, 1.4, 1.9]), np.array([2, 3, 3]),
                np.zeros((1, 8)), np.full(3, -1))
    f.marginal_row_ahead(*readings, key=(owner, 0, 3))  # at t = 1.5: the first two readings' times passed
    f.state[:] = saved                                    # back to t = 0.9, before every reading's time
    fresh = dbn.ForwardFilter(model, saved)
    np.testing.assert_array_equal(f.marginal_row_ahead(*readings, key=(owner, 0, 3)), fresh.marginal_row_ahead(*readings))


@pytest.mark.parametrize("transients", [
    {"X": ("A", "B"), "Y": ("C", "E"), "Z": ("B",)},  # the outermost axes; trailing axes; an inner one (a pass)
    {"Z": ("B", "D"), "Y": ("A", "C"), "V": ()},       # a leading axis with a trailing one (block sums); another
])                                                      # such (a pass); no parents
def test_transients_anywhere_in_the_layout_equal_the_dense_filter(transients):
    """Each way the marginals find a transient's parents' marginal (the outermost axes' joint, the
    trailing block, the block sums of one leading axis, a pass of its own), against the dense filter."""
    rng = np.random.default_rng(SEED)

    def rows(*shape):
        t = rng.random(shape) + 0.05
        return t / t.sum(axis=-1, keepdims=True)

    axes = {"A": 3, "B": 3, "C": 3, "D": 2, "E": 2}
    var = {n: Variable(n, [f"{n.lower()}{i}" for i in range(k)]) for n, k in axes.items()}
    cpts = [CPT(var[n], (), rows(k)) for n, k in axes.items()]
    channels = []
    for name, parents in transients.items():
        t, o = Variable(name, ["lo", "mid", "hi"]), Variable(f"O{name}", ["o0", "o1"])
        cpts += [CPT(t, tuple(var[q] for q in parents), rows(*[axes[q] for q in parents], 3)),
                 CPT(o, (t,), rows(3, 2))]
        channels.append(Channel(f"o{name}", f"O{name}", 0.02, 0.3))
    transitions = {n: Relaxation(tau=1.0 + i, length=2.0 + i) for i, n in enumerate(axes)}
    model = DynamicNetwork(BayesNet(cpts), transitions, channels)
    fast, dense = model.filter(), DenseFilter(model)
    t = s = 0.0
    for e in range(12):
        t += float(rng.exponential(0.5))
        s += float(rng.exponential(1.0))
        ch = channels[e % len(channels)].name
        value = int(rng.integers(2))
        assert fast.step(t, s, ch, value) == K.OK
        dense.step(t, s, ch, value)
        got, want = fast.marginals(), dense.marginals()
        for v in want:
            np.testing.assert_allclose(got[v], want[v], rtol=0, atol=1e-12, err_msg=f"{v} event {e}")


def test_birth_death_chain_with_parents_anywhere_equals_dense_filter():
    """Chains given parents that are outer axes (one kernel per outer block) and inner ones
    (one per entry), on a state where both occur, against the dense filter."""
    rng = np.random.default_rng(SEED)

    def rows(*shape):
        t = rng.random(shape) + 0.05
        return t / t.sum(axis=-1, keepdims=True)

    a, b = Variable("A", ["a0", "a1", "a2"]), Variable("B", ["b0", "b1"])
    d, e = Variable("D", ["d0", "d1", "d2", "d3"]), Variable("E", ["e0", "e1", "e2"])
    obs = Variable("O", ["o0", "o1", "o2"])
    net = BayesNet([CPT(a, (), rows(3)), CPT(b, (a,), rows(3, 2)), CPT(d, (a,), rows(3, 4)),
                    CPT(e, (b,), rows(2, 3)), CPT(obs, (d, e), rows(4, 3, 3))])
    transitions = {"A": CTMC(np.array([[-0.4, 0.3, 0.1], [0.2, -0.2, 0.0], [0.5, 0.5, -1.0]])),
                   "B": Relaxation(tau=3.0), "D": BirthDeath(tau=2.0), "E": BirthDeath(tau=1.0, clock="distance")}
    model = DynamicNetwork(net, transitions, [Channel("o", "O", 0.05, 0.3), Channel("direct", "D", 0.02, 0.0)])
    mi = model.compiled.mi
    ops = mi[mi[K.I_OPS]:mi[K.I_OPS] + K.OP_W * len(model.order)].reshape(-1, K.OP_W)
    per_outer = {v: int(ops[i][9]) for i, v in enumerate(model.order)}
    assert per_outer["D"] == 1 and per_outer["E"] == 0, model.persistent  # both paths are taken
    fast, dense = model.filter(), DenseFilter(model)
    for i, (t, s, ch, value, scores) in enumerate(random_stream(rng, model, 80)):
        assert fast.step(t, s, ch, value, scores) == K.OK
        dense.step(t, s, ch, value, scores)
        assert_same(fast, dense, f"event {i}")


def test_birth_death_rates_and_bad_rows():
    pi = np.array([0.5, 0.3, 0.2, 0.0])
    q = BirthDeath(tau=10.0).generator(pi)
    assert np.all(q[np.abs(np.subtract.outer(range(4), range(4))) > 1] == 0)  # neighbours only
    np.testing.assert_allclose(pi @ q, 0.0, atol=1e-15)  # pi is stationary
    assert q[1, 0] == pytest.approx(0.1) and q[0, 1] == pytest.approx(0.1 * 0.3 / 0.5)
    assert q[2, 3] == 0.0  # never into a state of probability zero
    with pytest.raises(ValueError, match="contiguous"):
        BirthDeath(tau=1.0).generator([0.5, 0.0, 0.5])
    with pytest.raises(ValueError, match="finite number > 0"):
        BirthDeath(tau=0.0)
    var, par = Variable("Z", ["z0", "z1", "z2"]), Variable("Y", ["y0", "y1"])
    net = BayesNet([CPT(par, (), [0.5, 0.5]), CPT(var, (par,), [[0.5, 0.5, 0.0], [0.4, 0.0, 0.6]])])
    with pytest.raises(ValueError, match="Z: a birth-death chain needs"):
        DynamicNetwork(net, {"Y": CTMC.uniform_jumps(2, 1.0), "Z": BirthDeath(tau=1.0)}, [])


def test_no_transition_freezes_a_warm_pavement_within_seconds():
    """T and S_T step between neighbouring classes only, so from T1 (above 5 degC) to T3 or T4
    (below 0 degC) takes two steps: its prior probability grows as (t / tau)^2 / 2, below 1e-4
    within 10 s whatever the air temperature class (a relaxation toward Table 2 would allow
    1e-4 per second), while a single step stays possible and T returns to Table 2 in the long run."""
    model = dbn.road_model()
    for var in ("T", "S_T"):
        k = model.transition_tensor(var, 10.0, 100.0, (0.0, 10.0))
        assert k[..., 0, 2:].max() < 1e-4, var
        assert k[..., 0, 1].max() > 1e-3, var
        assert model.transition_tensor(var, 60.0, 600.0, (0.0, 60.0))[..., 0, 2:].max() < 2e-3, var
    long = model.transition_tensor("T", 1e6, 0.0, (0.0, 1e6))
    np.testing.assert_allclose(long, np.broadcast_to(model.slice.cpts["T"].table[:, None, :], long.shape),
                               atol=1e-9)


def test_the_slow_chains_tick_and_stay_within_their_bound_of_the_continuous_model():
    """The precipitation, air-temperature class and pavement temperature move every slow_tick seconds
    only: between ticks a step leaves them alone (no work), and over a minute of a realistic stream
    the ticked filter's marginals stay within 3 x TICK_MOVE (one per ticked chain) of the continuous
    model's; a chain too fast for the tick (a precipitation dwell of 20 s) stays continuous."""
    ticked_model, continuous = dbn.road_model(), dbn.road_model(slow_tick=0.0)
    assert ticked_model.ticked == ("P", "S_T", "T") and continuous.ticked == ()
    assert dbn.road_model(precipitation_dwell=20.0).ticked == ("S_T", "T")
    for var in ticked_model.ticked:
        between = ticked_model.transition_tensor(var, 0.4, 6.0, (10.05, 10.45))
        np.testing.assert_array_equal(between, np.broadcast_to(np.eye(between.shape[-1]), between.shape))
        across = ticked_model.transition_tensor(var, 0.1, 1.5, (10.45, 10.55))
        np.testing.assert_allclose(across, continuous.transition_tensor(var, 0.5, 7.5), rtol=1e-12, atol=1e-15)
    rng = np.random.default_rng(SEED)
    names = ["camera", "rcs_left", "rcs_right", "air_temperature", "friction_observer", None]
    times = np.sort(rng.uniform(0.0, 60.0, 6000))
    channels = [names[i] for i in rng.integers(len(names), size=times.size)]
    values, _ = continuous.sample(times, 15.0 * times, channels, rng)
    index = continuous.compiled.channel_index
    args = (times, 15.0 * times, [index[c] if c else -1 for c in channels], values)
    fast, _, _ = continuous.filter().run(*args)
    slow, _, _ = ticked_model.filter().run(*args)
    # the ticked chains are laid out last, the continuous model's state in another order: by name
    gap = max(np.abs(slow[:, sl] - fast[:, continuous.compiled.out_slices[v]]).max()
              for v, sl in ticked_model.compiled.out_slices.items())
    assert 0 < gap < 3 * dbn.road.TICK_MOVE


def test_friction_ranks_split_table_4_into_equal_parts():
    table = dbn.paper_network().cpts["mu_max"].table
    parts = quantile_rows(table, 8)
    np.testing.assert_allclose(parts.sum(axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(parts.mean(axis=-2), table, atol=1e-12)  # the uniform rank gives the row back
    # each rank holds the row's mass between two quantiles: a monotone coupling of rank and friction
    means = parts @ np.arange(8)
    assert np.all(np.diff(means, axis=-1) >= -1e-12)
    np.testing.assert_allclose(quantile_rows(np.array([0.5, 0.5]), 4), [[1, 0], [1, 0], [0, 1], [0, 1]])


def _mu_width(f):
    from streams.filter import mu_intervals
    lo, hi = mu_intervals(f.marginals()["mu_max"][None, :], 0.9)
    return float(hi[0] - lo[0])


def test_a_friction_estimate_narrows_mu_max_over_the_road_after_it():
    """With persistent_friction an observer burst on dry asphalt narrows the mu_max interval for
    the next tens of metres, the narrowing fades over friction_length back to Table 4, and a
    change of pavement changes mu_max at once; without it the burst informs only its instant."""
    widths = {}
    for persistent in (True, False):
        model = dbn.road_model(persistent_friction=persistent)
        f = model.filter()
        t = s = 0.0
        for _ in range(300):  # 10 s of dry asphalt at 10 m/s
            f.step(t, s, "camera", "AD")
            t, s = t + 1 / 30, s + 1 / 3
        table4 = _mu_width(f)
        for _ in range(100):  # 2 s of observer estimates in class mu6
            f.step(t, s, "friction_observer", "FO6")
            t, s = t + 0.02, s + 0.2
        got, start = {}, s
        for metres in (20, 50, 1500):
            while s < start + metres:
                f.step(t, s, "camera", "AD")
                t, s = t + 1 / 30, s + 1 / 3
            got[metres] = _mu_width(f) / table4
        widths[persistent] = got
        mu = f.marginals()["mu_max"]
        for _ in range(60):  # the pavement turns to wet cobblestone
            f.step(t, s, "camera", "CbW")
            t, s = t + 1 / 30, s + 1 / 3
        assert f.marginals()["mu_max"][:4].sum() > 0.5 > mu[:4].sum()
    assert widths[True][20] < 0.6 and widths[True][50] < 0.7, widths
    assert widths[True][1500] == pytest.approx(1.0, abs=0.05), widths
    assert widths[False][20] > 0.95 and widths[False][1500] == pytest.approx(1.0, abs=0.05), widths


# -- the static network as a special case -------------------------------------

def test_static_posteriors_with_extensions_off(paper_net):
    model = dbn.road_model(rcs_lag=False, camera_mode=False, tempering=False, outlier=0.0)
    rng = np.random.default_rng(SEED)
    nodes = {"camera": "S_C", "rcs_left": "S_RCS1", "rcs_right": "S_RCS2",
             "air_temperature": "S_T", "friction_observer": "S_FO"}
    compared = 0
    for _ in range(150):
        chosen = [c for c in nodes if rng.random() < 0.8]
        rng.shuffle(chosen)
        evidence = {}
        f = model.filter()
        ok = True
        for ch in chosen:
            k = ROAD_CHANNELS[ch]
            if rng.random() < 0.3:
                vec = rng.random(k) + 0.01
                evidence[nodes[ch]] = vec
                status = f.step(12.5, 40.0, ch, scores=vec)
            else:
                v = int(rng.integers(k))
                evidence[nodes[ch]] = v
                status = f.step(12.5, 40.0, ch, v)
            ok = ok and status == K.OK
        if paper_net.evidence_probability(evidence) == 0.0:
            assert not ok
            continue
        assert ok
        got = f.marginals()
        for var in ("R", "W", "T", "P", "S_T", "mu_max"):
            np.testing.assert_allclose(got[var], paper_net.query(var, evidence), rtol=0, atol=1e-12,
                                       err_msg=f"{var} given {evidence}")
        compared += 1
    assert compared > 100


def test_prior_is_the_static_prior(paper_net):
    model = dbn.road_model(rcs_lag=False, camera_mode=False)
    f = model.filter()
    f.step(0.0, 0.0)
    for var, post in f.marginals().items():
        np.testing.assert_allclose(post, paper_net.query(var, {}), rtol=0, atol=1e-15)


# -- transitions --------------------------------------------------------------

@pytest.mark.parametrize("generator", [
    CTMC.uniform_jumps(3, 200.0).generator,                                  # relaxation form
    CTMC.birth_death(4, 3600.0).generator,                                   # symmetric: eigen form
    np.array([[-1.0, 0.9, 0.1], [0.1, -1.0, 0.9], [0.9, 0.1, -1.0]]),        # complex eigenvalues
    np.array([[-1.0, 1.0, 0.0], [0.0, -1.0, 1.0], [0.0, 0.0, 0.0]]),         # defective
    np.array([[-5.0, 4.0, 1.0], [0.001, -0.002, 0.001], [2.0, 0.0, -2.0]]),  # stiff
])
def test_chain_kernel_agrees_with_expm(generator):
    var = Variable("Z", [f"z{i}" for i in range(generator.shape[0])])
    k = var.card
    model = DynamicNetwork(BayesNet([CPT(var, (), np.full(k, 1.0 / k))]), {"Z": CTMC(generator)}, [])
    stationary = CTMC(generator).stationary()
    rate = np.abs(np.diag(generator)).max()
    for t in (1e-9, 1e-3, 0.37, 1.0, 17.0, 1e3, 1e6, 1e9):
        for start in range(k):
            f = model.filter()
            f.state[f.compiled.belief] = np.eye(k)[start]
            f.step(0.0, 0.0)
            f.step(t, 0.0)
            # scipy's expm squares its way to long times and loses accuracy there
            # itself; far beyond the slowest rate the exact answer is the stationary law
            want = scipy.linalg.expm(generator * t)[start] if t * rate <= 1e4 else stationary
            if t * rate > 1e4 and np.linalg.matrix_rank(generator) < k - 1:
                continue  # more than one closed class: no single stationary law
            np.testing.assert_allclose(f.belief, want, rtol=0, atol=1e-12, err_msg=f"t={t}")


def test_chain_kernels_kept_for_alternating_steps_are_the_right_ones():
    # two steps' kernels are kept per chain; a third replaces the one used least recently
    generator = CTMC.birth_death(4, 2.0).generator
    var = Variable("Z", [f"z{i}" for i in range(4)])
    model = DynamicNetwork(BayesNet([CPT(var, (), np.full(4, 0.25))]), {"Z": CTMC(generator)}, [])
    f = model.filter()
    f.state[f.compiled.belief] = np.eye(4)[0]
    f.step(0.0, 0.0)
    want, t = np.eye(4)[0], 0.0
    for dt in (0.25, 0.75, 0.25, 1.5, 0.75, 0.25, 1.5, 1.5, 0.75):  # exact in binary: the kept steps recur
        t += dt
        f.step(t, 0.0)
        want = want @ scipy.linalg.expm(generator * dt)
        np.testing.assert_allclose(f.belief, want, rtol=0, atol=1e-14, err_msg=f"t={t}")


@pytest.mark.parametrize("generator, message", [
    ([[-1.0, 1.0], [1.0, -0.9]], "row 1 sums to"),
    ([[-1.0, 1.0], [-0.5, 0.5]], "off-diagonal rates must be >= 0"),
    ([[-1.0, 1.0, 0.0]], "square"),
    ([[np.nan, 0.0], [0.0, 0.0]], "finite"),
    ("abc", "a generator must be a square matrix of rates, got 'abc'"),
    ([[0.0, "x"], [0.0, 0.0]], "a generator must be a square matrix of rates"),
])
def test_bad_generators(generator, message):
    with pytest.raises(ValueError, match=message):
        CTMC(generator)


def test_bad_relaxation_and_channel():
    with pytest.raises(ValueError, match="tau must be a number >= 0"):
        Relaxation(tau=-1.0)
    with pytest.raises(ValueError, match="outlier probability must be 0 or in"):
        Channel("c", "S_C", outlier=1.0)
    with pytest.raises(ValueError, match="outlier probability must be 0 or in"):
        Channel("c", "S_C", outlier=1e-300)
    with pytest.raises(ValueError, match="unknown road-model parameters"):
        dbn.road_model(segment_lenght=100.0)
    with pytest.raises(ValueError, match="must be > 0"):
        dbn.road_model(rcs_tau=0.0)
    with pytest.raises(ValueError, match="rcs_tau must be > 0 and finite"):
        dbn.road_model(rcs_tau=math.inf)
    with pytest.raises(ValueError, match="road-model parameter rcs_tau must be a number"):   # had been TypeError
        dbn.road_model(rcs_tau=None)
    with pytest.raises(ValueError, match="road_model: tempering must be True or False, got 'no'"):  # 'no' was true
        dbn.road_model(tempering="no")


def test_relaxation_zero_tau_redraws_from_the_table():
    tr = Relaxation(tau=0.0)
    np.testing.assert_allclose(tr.matrix(1e-6, 0.0, np.array([0.2, 0.8])), [[0.2, 0.8], [0.2, 0.8]])
    np.testing.assert_array_equal(tr.matrix(0.0, 0.0, np.array([0.2, 0.8])), np.eye(2))


# -- behaviour over time --------------------------------------------------------

def test_long_gap_returns_to_the_stationary_law():
    model = dbn.road_model()
    f = model.filter()
    f.step(0.0, 0.0, "camera", 6)
    f.step(0.1, 1.0, "rcs_left", 2)
    f.step(0.2, 2.0, "air_temperature", scores=[0.0, 0.1, 0.9, 0.0])
    f.step(1e7, 1e7)
    stationary = model.dense_transition(1e7, 1e7, (0.2, 1e7))[0]
    np.testing.assert_allclose(f.belief, stationary, rtol=0, atol=1e-10)
    got = f.marginals()
    for var in ("R", "P", "S_T"):
        np.testing.assert_allclose(got[var], 1.0 / len(got[var]), rtol=0, atol=1e-12)
    mode = model.transitions["M"].stationary()
    np.testing.assert_allclose(got["M"], mode, rtol=0, atol=1e-12)


def posterior_after_frames(model, rate, duration, scores, speed=0.0):
    """Camera frames from a car standing still (by default), so that the pavement cannot change."""
    f = model.filter()
    f.step(0.0, 0.0, "air_temperature", scores=[1.0, 0.0, 0.0, 0.0])
    n = int(round(rate * duration))
    for i in range(1, n + 1):
        f.step(i / rate, speed * i / rate, "camera", scores=scores)
    return f.marginals()


def test_camera_frames_decorrelate_with_distance():
    """Frames count for more the more road they show: over 20 m of road the camera's evidence at
    20 m/s (a quarter of the frames of 5 m/s) is more than 0.6 of that at 5 m/s, where tempering
    in time alone would make it 0.25; 4 s of frames at a standstill, all of one patch of road,
    count for less than half of 4 s at 5 m/s."""
    # a pavement that does not change over the distance
    model = dbn.road_model(camera_mode=False, outlier=0.0, segment_length=1e9)
    weak_cw = [0.12, 0.12, 0.12, 0.28, 0.12, 0.12, 0.12]

    def log_odds(speed, duration):
        r = posterior_after_frames(model, 30.0, duration, weak_cw, speed)["R"]
        return np.log(r[1] / r[0])

    slow, fast, still = log_odds(5.0, 4.0), log_odds(20.0, 1.0), log_odds(0.0, 4.0)
    assert fast > 0.6 * slow, (slow, fast)
    assert still < 0.5 * slow, (still, slow)


def test_tempering_makes_the_camera_rate_matter_little():
    """k frames at 2f against k/2 frames at f (15 and 30 Hz, camera rates): the evidence for
    concrete, as log-odds."""
    weak_cw = [0.12, 0.12, 0.12, 0.28, 0.12, 0.12, 0.12]
    gaps = {}
    # without the camera mode and the outlier floor, which cap a camera's weight by themselves
    for name, model in (("tempered", dbn.road_model(camera_mode=False, outlier=0.0)),
                        ("plain", dbn.road_model(camera_mode=False, outlier=0.0, tempering=False))):
        odds = []
        for rate in (15.0, 30.0):
            r = posterior_after_frames(model, rate, 2.0, weak_cw)["R"]
            odds.append(np.log(r[1] / r[0]))
        gaps[name] = (odds[1] - odds[0]) / odds[0]  # relative gain from doubling the frame rate
    assert abs(gaps["tempered"]) < 0.1, gaps
    assert gaps["plain"] > 0.5, gaps


def test_camera_fault_is_explained_as_a_fault():
    """A long run of snow labels at +15 degC with both RCS reporting water: wet, camera degraded."""
    model = dbn.road_model()
    f = model.filter()
    f.step(0.0, 0.0, "air_temperature", scores=[1.0, 0.0, 0.0, 0.0])
    for i in range(1, 151):
        t = i * 0.1
        f.step(t, 1.5 * i, "camera", 6)
        if i % 2 == 0:
            f.step(t, 1.5 * i, "rcs_left", 2)
            f.step(t, 1.5 * i, "rcs_right", 2)
    got = f.marginals()
    assert got["W"][1] > 0.95, got["W"]
    assert got["M"][1] > 0.9, got["M"]


# -- robustness -------------------------------------------------------------

def test_adversarial_streams_stay_finite_and_normalised():
    model = dbn.road_model()
    f = model.filter()
    rng = np.random.default_rng(SEED)
    # contradictory evidence, over and over: snow at +30 degC with water, dry and slip
    for i in range(2000):
        t = i * 0.01
        f.step(t, 0.2 * i, "camera", 6)
        f.step(t, 0.2 * i, "rcs_left", 2)
        f.step(t, 0.2 * i, "rcs_right", 0)
        f.step(t, 0.2 * i, "friction_observer", int(rng.integers(8)))
        f.step(t, 0.2 * i, "air_temperature", scores=[1.0, 0.0, 0.0, 0.0] if i % 2 else [0, 0, 0, 1.0])
        assert math.isfinite(f.log_evidence)
    b = f.belief
    assert np.all(np.isfinite(b)) and b.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.all((b == 0.0) | (b >= K.FLOOR))


def test_a_million_events_of_one_sensor():
    model = dbn.road_model()
    f = model.filter()
    n = 1_000_000
    times = np.arange(n) * 0.01
    out, logev, status = f.run(times, times * 20.0, np.zeros(n, np.int64), np.full(n, 3, np.int64))
    assert np.all(status == K.OK)
    assert np.all(np.isfinite(out)) and np.all(np.isfinite(logev))
    np.testing.assert_allclose(out[:, model.compiled.out_slices["W"]].sum(axis=1), 1.0, rtol=0, atol=1e-12)
    b = f.belief
    assert np.all((b == 0.0) | (b >= K.FLOOR)), "subnormal numbers in the belief"


def test_rejected_steps_leave_the_state_unchanged():
    f = dbn.road_model(outlier=0.0, tempering=False).filter()
    f.step(1.0, 10.0, "air_temperature", scores=[1.0, 0.0, 0.0, 0.0])
    f.step(2.0, 20.0, "rcs_left", 2)
    before = f.state.copy()
    assert f.step(1.5, 30.0, "camera", 0) == K.REJECT_TIME
    np.testing.assert_array_equal(f.state, before)
    assert f.step(3.0, 15.0, "camera", 0) == K.REJECT_DISTANCE
    np.testing.assert_array_equal(f.state, before)
    # the air temperature class cannot be above 5 degC and at most -21 degC at one instant
    assert f.step(2.5, 25.0, "air_temperature", scores=[0.0, 0.0, 0.0, 1.0]) == K.OK
    before = f.state.copy()
    assert f.step(2.5, 25.0, "air_temperature", scores=[1.0, 0.0, 0.0, 0.0]) == K.REJECT_ZERO
    np.testing.assert_array_equal(f.state, before)
    # ... nor at a later instant when the evidence of the step makes it impossible, before its predict
    assert f.step(2.6, 26.0, "camera", 1) == K.OK
    assert not np.array_equal(f.state, before)


def test_bad_readings_raise():
    f = dbn.road_model().filter()
    with pytest.raises(ValueError, match="unknown channel 'lidar'"):
        f.step(0.0, 0.0, "lidar", 1)
    with pytest.raises(ValueError, match="state index 7 is out of range for S_C"):
        f.step(0.0, 0.0, "camera", 7)
    with pytest.raises(ValueError, match="a likelihood needs 7 finite non-negative entries"):
        f.step(0.0, 0.0, "camera", scores=[0.5, 0.5])
    assert not f.started


def test_batch_indices_must_be_whole_numbers():
    """A float channel or state index had been cut to an integer: 1.7 read as 1."""
    f = dbn.road_model().filter()
    camera = f.compiled.channel_index["camera"]
    with pytest.raises(ValueError, match="values must be whole numbers \\(indices\\), got 1.7"):
        f.run([0.0, 0.1], [0.0, 1.0], [camera, camera], [1.0, 1.7])
    with pytest.raises(ValueError, match="channels must be integer indices, not <U6"):
        f.run([0.0], [0.0], ["camera"], [1])
    assert not f.started
    out, _, status = f.run([0.0, 0.1], [0.0, 1.0], [float(camera)] * 2, [1.0, 1.0])   # whole floats are indices
    assert np.all(np.isfinite(out)) and f.started
    with pytest.raises(ValueError, match="ahead values must be whole numbers \\(indices\\), got 1.7"):
        f.message_ahead("camera", [5.0], [0.1], [1.7], np.zeros((1, 7)), [-1])


def test_kernels_are_cached_on_disk():
    for fn in (K.step, K.run, K.marginals):
        assert type(fn._cache).__name__ != "NullCache"


# -- sampling from the model ------------------------------------------------------

def test_sampled_chain_steps_follow_expm():
    """The sampler's jumps of a chain over one gap have the law of expm(Q dt)."""
    q = np.array([[-1.0, 0.9, 0.1], [0.1, -1.0, 0.9], [0.9, 0.1, -1.0]])
    var = Variable("Z", ["a", "b", "c"])
    model = DynamicNetwork(BayesNet([CPT(var, (), [1.0, 0.0, 0.0])]), {"Z": CTMC(q)}, [])
    rng = np.random.default_rng(SEED)
    ends = [model.sample([0.0, 0.7], [0.0, 0.0], [None, None], rng)[1][1, 0] for _ in range(20000)]
    freq = np.bincount(ends, minlength=3) / len(ends)
    np.testing.assert_allclose(freq, scipy.linalg.expm(q * 0.7)[0], rtol=0, atol=0.015)


def test_filter_tracks_a_drive_sampled_from_the_model():
    model = dbn.road_model()
    rng = np.random.default_rng(SEED)
    n = 3000
    times = np.cumsum(rng.exponential(0.05, n))
    odometer = 15.0 * times
    names = [str(x) for x in rng.choice(list(model.channels), size=n, p=[0.4, 0.2, 0.2, 0.05, 0.15])]
    readings, truth = model.sample(times, odometer, names, rng)
    f = model.filter()
    index = model.compiled.channel_index
    out, _, status = f.run(times, odometer, [index[x] for x in names], readings)
    assert np.all(status == K.OK)
    for var in ("R", "W"):
        guess = out[:, model.compiled.out_slices[var]].argmax(axis=1)
        accuracy = np.mean(guess[200:] == truth[200:, model.axis[var]])
        assert accuracy > 0.9, f"{var}: {accuracy:.3f} (seed {SEED})"
