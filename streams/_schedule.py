"""The filter steps of a batch of in-order events, compiled: the odometer and the camera's look-ahead.

``schedule`` is ``RoadFilter._schedule`` over a whole batch (that method is
the reference, taken one event at a time by ``update``): every deferred camera
frame falls due at its own moment, before the event that passes it, and an
event's own step comes last. Only events with evidence take a step of their
own (and predictions, which ask for the belief at their time): a speed
sample, a hold (a bus sample without an estimate) or a deferred frame takes
none. The events arrive as columns of :class:`streams.filter.Readings`; the
steps leave as the batch kernel's columns (``dbn.ForwardFilter.run``).
"""
import math

from dbn._numba import jit

#: Readings' channel codes besides the model's channel indices (>= 0): a refused reading, a speed sample,
#: a prediction, and an event that carries nothing for the road (a bus sample without an estimate).
HOLD, REFUSED, SPEED, PREDICT = -4, -3, -2, -1
#: The longest a deferred frame's expected wait for its road [s]: at a crawl the road is an hour away or
#: more, and over an hour the model's time-bound transitions forget all the frame would say about now.
MAX_WAIT = 3600.0
#: Notes of an event: none, a camera frame applied at once (no speed yet), deferred by the look-ahead.
NOTE_NONE, NOTE_AT_ONCE, NOTE_DEFERRED = 0, 1, 2


@jit
def schedule(times, chan, obs, value, row, camera, look_ahead, dyn, q_due, q_tau, q_obs, q_row, q_tail,
             k_t, k_s, k_c, k_v, k_row, k_lo, k_hi, own, note, due_of):
    """The kernel steps of the events into ``k_*``; returns their number and the queue's new head and tail.

    ``dyn`` holds (latest event time, time and odometer of the latest speed sample, that speed) and is
    updated; the deferred frames (due odometer, expected time, state, soft row) wait in ``q_*[head:tail]``, from
    ``q_tail`` frames on entry (the queue must hold ``q_tail`` plus the batch's camera frames).
    ``own[e]`` is the step whose belief event e's row shows: its own step, or for an event that takes none
    (a refused reading, a speed sample, a hold, a deferred frame) the latest step before it (-1: none yet);
    ``note[e]`` its ``NOTE_*`` and ``due_of[e]`` a deferred frame's due odometer. Every step gets in
    ``k_lo``, ``k_hi`` the queue's frames that wait when it is taken, as ``_Dynamic.stepped``. A frame's
    expected time is when the vehicle gets to its road at the speed of the moment it is taken (at a
    standstill: that moment; at most ``MAX_WAIT`` later), and never before the frame's ahead of it."""
    last_t, odo_t, odo_s, speed = dyn[0], dyn[1], dyn[2], dyn[3]
    head, tail, nk = 0, q_tail, 0
    for e in range(times.shape[0]):
        c = chan[e]
        note[e] = NOTE_NONE
        if c == REFUSED:
            own[e] = nk - 1
            continue
        t = times[e]
        s = odo_s if math.isnan(speed) else odo_s + speed * max(t - odo_t, 0.0)
        while head < tail and q_due[head] <= s:
            due = q_due[head]
            at = odo_t + (due - odo_s) / speed if speed > 0.0 else odo_t
            k_t[nk] = min(max(at, last_t), t)
            k_s[nk] = due
            k_c[nk] = camera
            k_v[nk] = q_obs[head]
            k_row[nk] = q_row[head]
            head += 1
            k_lo[nk] = head
            k_hi[nk] = tail
            nk += 1
        if c == SPEED or c == HOLD:  # no evidence: no step of its own (the next step's prediction spans it)
            if c == SPEED:
                odo_s, odo_t, speed = s, t, value[e]
            own[e] = nk - 1
        elif c == camera and look_ahead > 0.0 and not math.isnan(speed):
            due = s + look_ahead  # the odometer only grows: the queue stays in due order
            q_due[tail] = due
            q_tau[tail] = t + min(look_ahead / speed, MAX_WAIT) if speed > 0.0 else t
            if tail > head:
                q_tau[tail] = max(q_tau[tail], q_tau[tail - 1])
            q_obs[tail] = obs[e]
            q_row[tail] = row[e]
            tail += 1
            note[e] = NOTE_DEFERRED
            due_of[e] = due
            own[e] = nk - 1
        else:
            k_t[nk] = t
            k_s[nk] = s
            k_c[nk] = -1
            k_v[nk] = 0
            k_row[nk] = -1
            k_lo[nk] = head
            k_hi[nk] = tail
            if c >= 0:
                if c == camera and look_ahead > 0.0:
                    note[e] = NOTE_AT_ONCE
                k_c[nk] = c
                k_v[nk] = obs[e]
                k_row[nk] = row[e]
            own[e] = nk
            nk += 1
        if t > last_t:
            last_t = t
    dyn[0], dyn[1], dyn[2], dyn[3] = last_t, odo_t, odo_s, speed
    return nk, head, tail


@jit
def gather_rows(out, own, columns, num):
    """``num[e, j]`` <- ``out[own[e], columns[j]]`` for every event e with a step (``own[e] >= 0``, as
    :func:`schedule` gives it): each event's row, in one pass, from the kernel's rows of the steps."""
    for e in range(own.shape[0]):
        s = own[e]
        if s < 0:
            continue
        for j in range(columns.shape[0]):
            num[e, j] = out[s, columns[j]]
