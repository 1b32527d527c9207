"""roadbn's dynamic road model: the paper's slice, extended over time and distance.

``road_model()`` builds a :class:`~dbn.dynamic.DynamicNetwork` whose slice is
the paper's network (with the extensions switched off it *is* the paper's
network) plus, with the extensions on:

* ``rcs_lag``: a hidden node ``W_RCS``, the wetness as the acoustic sensors
  currently report it, relaxing toward W with the sensors' time constant; the
  RCS CPT of Table 6 hangs on it (and on R) instead of on W;
* ``camera_mode``: a hidden node ``M`` {nominal, degraded} with sticky
  transitions; the camera CPT is the nominal confusion matrix in mode nominal
  and a documented degraded matrix in mode degraded;
* ``tempering``: each channel's readings are tempered by its decorrelation
  time and length (see :class:`~dbn.dynamic.Channel`): the camera's by the
  distance its region of interest moves on, the others' by time;
* ``persistent_friction``: a hidden node ``mu_rank``, the road's rank within
  Table 4's row: mu_max given (R, W, mu_rank) is the part of the row between
  the quantiles mu_rank / 8 and (mu_rank + 1) / 8 (:func:`quantile_rows`), so
  that averaged over the uniform rank it is Table 4 itself. mu_rank keeps its
  value along the road and is redrawn, uniformly, over ``friction_length``
  metres (and ``friction_tau`` seconds at a standstill); mu_max stays
  transient. A friction-observer estimate then narrows mu_max over the
  stretch after it, and a change of pavement or weather still changes mu_max
  at once (the rank carries over, the row is the new one's). The state grows
  by the rank's 8 states (1,728 to 13,824 entries in the default model), and
  the time per event with it.

Transitions (defaults and their reasoning in ``data/road_model.json``): R is a
chain in distance with uniform jumps; P and S_T are chains in time with
uniform stationary laws (S_T steps between neighbouring classes only); T is a
birth-death chain given S_T whose stationary law is Table 2, so it too moves
between neighbouring classes only (the three on a ticked clock, ``slow_tick``:
their time advances in steps of half a second, see :data:`TICK_MOVE`); W and
W_RCS relax toward their slice CPTs
(Table 3, and W itself); mu_rank relaxes toward uniform; mu_max is
transient, drawn from Table 4 given (R, W) (and the rank) at every slice, as
in the paper's slice.
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .dynamic import Channel, DynamicNetwork
from .network import CPT, BayesNet, Variable
from .paper import DATA, camera_matrix, camera_row, paper_network
from .transitions import CTMC, BirthDeath, Relaxation

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

ROAD_FILE = DATA / "road_model.json"
_DOC = json.loads(Path(ROAD_FILE).read_text())
#: Default parameters (seconds and metres) with the reasoning in road_model.json.
DEFAULTS: dict[str, float] = {k: v["value"] for k, v in _DOC["parameters"].items()}
DEFAULT_OUTLIER, DEFAULT_DECORRELATION, DEFAULT_DECORRELATION_LENGTH = (
    {k: v for k, v in _DOC[section].items() if k != "why"}  # per channel
    for section in ("outlier", "decorrelation", "decorrelation_length"))
#: Evidence channels and the node each observes.
CHANNEL_NODES = {"camera": "S_C", "rcs_left": "S_RCS1", "rcs_right": "S_RCS2",
                 "air_temperature": "S_T", "friction_observer": "S_FO"}


#: Parameters of :data:`DEFAULTS` that 0 switches off instead of being a rate.
MAY_BE_ZERO = tuple(k for k, v in _DOC["parameters"].items() if v.get("min") == 0.0)
#: A chain on the time clock ticks (every ``slow_tick`` seconds, see :mod:`dbn.transitions`) when its
#: fastest rate of leaving a state times the tick is at most this: one tick then moves at most 0.1 %
#: of its probability, which is how far the ticked model's prediction can be from the continuous one's.
TICK_MOVE = 1e-3

#: States of the friction rank ``mu_rank`` (``persistent_friction``): equal parts of Table 4's rows.
FRICTION_RANKS = 8


def quantile_rows(table: np.ndarray, ranks: int) -> np.ndarray:
    """P(mu | parents, rank): the part of each row between its quantiles rank / ranks and
    (rank + 1) / ranks, scaled to sum to 1, so that the mean over the ranks is the row itself
    (a class straddling a quantile is shared between the ranks on either side)."""
    cdf = np.concatenate([np.zeros(table.shape[:-1] + (1,)), np.cumsum(table, axis=-1)], axis=-1)
    cdf /= cdf[..., -1:]
    u = np.arange(ranks + 1) / ranks
    lo, hi = u[:-1, None], u[1:, None]  # (ranks, 1) against the classes' cdf steps
    part = np.clip(np.minimum(cdf[..., None, 1:], hi) - np.maximum(cdf[..., None, :-1], lo), 0.0, None)
    return part / part.sum(axis=-1, keepdims=True)


def degraded_camera_matrix() -> np.ndarray:
    d = _DOC["degraded_camera"]
    return camera_matrix(d["matrix"], units=d["units"], name="degraded camera matrix")


def _per_channel(value, defaults: Mapping[str, float], what: str) -> dict[str, float]:
    if value is None:
        return dict(defaults)
    if isinstance(value, Mapping):
        unknown = set(value) - set(CHANNEL_NODES)
        if unknown:
            raise ValueError(f"{what} names unknown channels {sorted(unknown)}; channels are {list(CHANNEL_NODES)}")
        return {**defaults, **{k: float(v) for k, v in value.items()}}
    return {k: float(value) for k in defaults}


#: The paper's tables that ``road_model(tables=...)`` may replace (the camera's matrices are set
#: through ``camera`` and ``degraded_camera``).
REPLACEABLE_TABLES = ("R", "P", "S_T", "T", "W", "mu_max", "S_FO", "S_RCS1", "S_RCS2")


def paper_slice(camera: str | Path | ArrayLike | None = None,
                tables: Mapping[str, ArrayLike] | None = None) -> BayesNet:
    """The paper's static network with the camera matrix ``camera`` and the CPTs in ``tables``
    (node -> array, :data:`REPLACEABLE_TABLES`) in place of the paper's."""
    cpts = dict(paper_network(camera=camera).cpts)
    for name, table in (tables or {}).items():
        if name not in REPLACEABLE_TABLES:
            raise ValueError(f"tables: {name!r} is not a replaceable table; they are {list(REPLACEABLE_TABLES)}")
        old = cpts[name]
        cpts[name] = CPT(old.variable, old.parents, table, source="replaced by the configuration")
    return BayesNet(cpts.values())


def road_model(rcs_lag: bool = True, camera_mode: bool = True, tempering: bool = True,
               persistent_friction: bool = False, outlier: float | Mapping[str, float] | None = None,
               camera: str | Path | ArrayLike | None = None,
               decorrelation: float | Mapping[str, float] | None = None,
               decorrelation_length: float | Mapping[str, float] | None = None,
               degraded_camera: ArrayLike | None = None,
               tables: Mapping[str, ArrayLike] | None = None, **params: float) -> DynamicNetwork:
    """The dynamic road model.

    ``outlier``: one probability for every channel or a mapping channel ->
    probability (defaults in ``road_model.json``); 0.0 removes the floor.
    ``camera``: the nominal confusion matrix (as for ``dbn.paper_network``);
    ``degraded_camera``: the matrix of the degraded mode (7x7 probabilities,
    by default the documented one in ``road_model.json``).
    ``tables``: replacements of the paper's CPTs (:data:`REPLACEABLE_TABLES`),
    node name -> array of the CPT's shape (parents' axes, then the node's).
    ``decorrelation``: seconds per channel (or one value), ``decorrelation_length``:
    metres per channel (or one value); 0 switches that clock off. ``params``
    override the defaults in :data:`DEFAULTS` (segment_length, ..., in s and m).
    """
    unknown = set(params) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"unknown road-model parameters {sorted(unknown)}; they are {sorted(DEFAULTS)}")
    for name, switch in (("rcs_lag", rcs_lag), ("camera_mode", camera_mode), ("tempering", tempering),
                         ("persistent_friction", persistent_friction)):
        if not isinstance(switch, (bool, np.bool_)):
            raise ValueError(f"road_model: {name} must be True or False, got {switch!r}")
    for k, v in params.items():
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise ValueError(f"road-model parameter {k} must be a number (seconds or metres), got {v!r}")
    par = {**DEFAULTS, **{k: float(v) for k, v in params.items()}}
    for k, v in par.items():
        if k in MAY_BE_ZERO:
            if not 0.0 <= v < math.inf:
                raise ValueError(f"road-model parameter {k} must be >= 0 and finite (0 switches it off), got {v!r}")
        elif not 0.0 < v < math.inf:
            raise ValueError(f"road-model parameter {k} must be > 0 and finite (seconds or metres), got {v!r}")

    def tick(exit_rate: float) -> float:
        return par["slow_tick"] if exit_rate * par["slow_tick"] <= TICK_MOVE else 0.0
    outliers = _per_channel(outlier, DEFAULT_OUTLIER, "outlier")
    decor = _per_channel(decorrelation, DEFAULT_DECORRELATION, "decorrelation")
    decor_s = _per_channel(decorrelation_length, DEFAULT_DECORRELATION_LENGTH, "decorrelation_length")

    paper = paper_slice(camera, tables)
    cpts = dict(paper.cpts)
    v = paper.variables
    if rcs_lag:
        w_rcs = Variable("W_RCS", v["W"].states)
        cpts["W_RCS"] = CPT(w_rcs, (v["W"],), np.eye(3), source="W_RCS starts equal to W")
        for n in ("S_RCS1", "S_RCS2"):
            old = cpts[n]
            cpts[n] = CPT(old.variable, (w_rcs, v["R"]), old.table, source=old.source + "; on W_RCS, not W")
    transitions = {
        "R": CTMC.uniform_jumps(3, par["segment_length"], clock="distance"),
        "P": CTMC.uniform_jumps(2, par["precipitation_dwell"], tick=tick(1.0 / par["precipitation_dwell"])),
        "S_T": CTMC.birth_death(4, par["air_class_dwell"], tick=tick(2.0 / par["air_class_dwell"])),
        "T": BirthDeath(tau=par["pavement_tau"], tick=tick(2.0 / par["pavement_tau"])),
        "W": Relaxation(tau=par["weather_tau"], length=par["weather_length"]),
    }
    if rcs_lag:
        transitions["W_RCS"] = Relaxation(tau=par["rcs_tau"])
    if persistent_friction:
        rank = Variable("mu_rank", tuple(f"q{i + 1}" for i in range(FRICTION_RANKS)))
        cpts["mu_rank"] = CPT(rank, (), np.full(rank.card, 1.0 / rank.card), source="uniform: a rank")
        old = cpts["mu_max"]
        cpts["mu_max"] = CPT(old.variable, (*old.parents, rank), quantile_rows(old.table, rank.card),
                             source=old.source + "; the road's rank within the row (mu_rank) picks its part")
        transitions["mu_rank"] = Relaxation(tau=par["friction_tau"], length=par["friction_length"])
    if camera_mode:
        mode_chain = CTMC.two_state((par["camera_nominal_dwell"], par["camera_degraded_dwell"]))
        mode = Variable("M", ("nominal", "degraded"))
        cpts["M"] = CPT(mode, (), mode_chain.stationary(), source="stationary law of the camera-mode chain")
        transitions["M"] = mode_chain
        nominal = cpts["S_C"].table
        degraded_m = (degraded_camera_matrix() if degraded_camera is None
                      else camera_matrix(degraded_camera, name="degraded camera matrix"))
        degraded = np.array([[degraded_m[camera_row(r, w)] for w in v["W"].states] for r in v["R"].states])
        cpts["S_C"] = CPT(v["S_C"], (v["R"], v["W"], mode), np.stack([nominal, degraded], axis=2),
                          source=cpts["S_C"].source + "; degraded matrix in mode M = degraded")
    channels = [Channel(name, node, outlier=outliers[name], decorrelation=decor[name] if tempering else 0.0,
                        decorrelation_length=decor_s[name] if tempering else 0.0)
                for name, node in CHANNEL_NODES.items()]
    return DynamicNetwork(BayesNet(cpts.values()), transitions, channels)


#: The Dirichlet prior's default strength: pseudo-readings per table row centred on the starting
#: table. A camera row is then the data's once it has some hundreds of frames, and a row that the
#: drives never visit (snow in summer) keeps the starting table.
PRIOR_STRENGTH = 50.0


#: The rates' prior in a fit: log-normal around the starting value, the start times or divided by
#: this factor at one standard deviation. Weak (a few readings outweigh it) but it holds a rate that
#: the drives hardly inform (the pavement temperature's time constant from drives of minutes, when
#: named) near its start instead of letting it wander along a flat likelihood.
RATE_PRIOR_FACTOR = 4.0


def fitted_rates(rcs_lag: bool = True, camera_mode: bool = True, persistent_friction: bool = False,
                 **_switches) -> tuple[str, ...]:
    """The parameters of :data:`DEFAULTS` that a fit adjusts by default, for a road model of these
    switches: the rates that drives of minutes inform. Not the air-temperature class's and the pavement
    temperature's (hours), nor mu_rank's at a standstill."""
    return (("segment_length", "precipitation_dwell", "weather_tau", "weather_length")
            + (("rcs_tau",) if rcs_lag else ())
            + (("camera_nominal_dwell", "camera_degraded_dwell") if camera_mode else ())
            + (("friction_length",) if persistent_friction else ()))


def rate_log_prior(values: Mapping[str, float], centre: Mapping[str, float],
                   factor: float = RATE_PRIOR_FACTOR) -> float:
    """The log density (up to a constant) of the positive parameters ``values`` under independent
    log-normal priors at ``centre`` with the standard deviation ``log(factor)``."""
    sd = math.log(factor)
    return -0.5 * sum((math.log(v / centre[k]) / sd) ** 2 for k, v in values.items())


SENSOR_TABLES = (("rcs_left", "S_RCS1"), ("rcs_right", "S_RCS2"), ("friction_observer", "S_FO"))


def _camera_rows(model: DynamicNetwork) -> tuple[np.ndarray, np.ndarray]:
    """For each row of the camera's CPT: its mode (0 nominal, 1 degraded) and its true class (S_C order)."""
    cpt = model.slice.cpts["S_C"]
    names = [p.name for p in cpt.parents]
    grid = np.indices([p.card for p in cpt.parents]).reshape(len(names), -1).T
    classes = np.array([camera_row(cpt.parents[names.index("R")].states[idx[names.index("R")]],
                                   cpt.parents[names.index("W")].states[idx[names.index("W")]]) for idx in grid])
    modes = grid[:, names.index("M")] if "M" in names else np.zeros(len(grid), np.int64)
    return modes, classes


def _camera_matrices(model: DynamicNetwork) -> np.ndarray:
    """The camera's confusion matrices (modes x 7 x 7) as the model's CPT holds them."""
    modes, classes = _camera_rows(model)
    cpt = model.slice.cpts["S_C"]
    out = np.zeros((int(modes.max()) + 1, 7, cpt.variable.card))
    out[modes, classes] = cpt.table.reshape(-1, cpt.variable.card)  # every row of a class holds its row
    return out


def sensor_log_prior(model: DynamicNetwork, centre: DynamicNetwork, strength: float = PRIOR_STRENGTH) -> float:
    """The log density (up to a constant) of the sensor tables of ``model`` under the Dirichlet prior of
    :func:`fit_sensor_tables`: ``strength`` times the sum of centre x log(table) over every row. EM on
    the log-likelihood plus this never decreases it."""
    pairs = [(_camera_matrices(model), _camera_matrices(centre))]
    pairs += [(model.slice.cpts[node].table, centre.slice.cpts[node].table) for _, node in SENSOR_TABLES]
    total = 0.0
    for table, c in pairs:
        total += float(np.sum(np.where(c > 0, c * np.log(np.where(c > 0, table, 1.0)), 0.0)))
    return strength * total


def fit_sensor_tables(model: DynamicNetwork, counts, strength: float = PRIOR_STRENGTH,
                      centre: DynamicNetwork | None = None) -> tuple[dict, dict]:
    """The MAP sensor tables of the road model from expected counts (:func:`dbn.fit.expected_counts` on
    ``model``), the prior centred on the tables of ``centre`` (a road model of the same switches; default
    ``model``; in EM, the starting model, so that the prior stays put): ``camera`` (the nominal 7x7
    confusion matrix, rows by true class in S_C order), ``degraded_camera`` (with ``camera_mode``), and
    ``tables`` (``S_RCS1``, ``S_RCS2``, ``S_FO`` in the shapes ``road_model(tables=...)`` takes).
    Returns (those, the counts behind each row: the same keys, a row total per table row)."""
    from .fit import map_table

    centre = centre or model
    fitted, behind = {}, {}
    n = counts.tables
    if "camera" in n:
        modes, classes = _camera_rows(model)
        prior = _camera_matrices(centre)
        total = np.zeros(prior.shape)
        np.add.at(total, (modes, classes), n["camera"])
        for m, key in enumerate(("camera", "degraded_camera")[:len(prior)]):
            fitted[key] = map_table(total[m], prior[m], strength, model.channels["camera"].outlier)
            behind[key] = total[m].sum(axis=1)
    tables = {}
    for channel, node in SENSOR_TABLES:
        if channel in n:
            table = centre.slice.cpts[node].table
            flat = table.reshape(-1, table.shape[-1])
            tables[node] = map_table(n[channel], flat, strength, model.channels[channel].outlier).reshape(table.shape)
            behind[node] = n[channel].sum(axis=1)
    fitted["tables"] = tables
    return fitted, behind
