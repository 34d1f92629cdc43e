"""Load construction: which series each load element of a case follows, and at what size.

A load element of a distribution feeder is rarely one customer: a 400 kW spot load is a street
or a block of flats, a 9 kW service transformer two or three houses. :class:`LoadConstruction`
says how the element's series is made from the customer profiles and how it is sized against
the element's snapshot kW (the feeder file's figure):

* ``construction="single"``: one customer series per element, from the class pools as
  :func:`jaxvvo.data.assign_profiles` draws them (cycling when loads outnumber series).
* ``construction="aggregate"``: the mean of ``N`` customer series, each normalised to mean 1,
  with ``N = round(kW / kw_per_customer)`` clipped to ``[1, max_customers]``. The customers'
  source of diversity (``diversity``):

  - ``"customers"``: the measured customer series of the element's class (drawn from ``mix``);
    the customers of all elements of a class walk one seeded random order of the class pool,
    so no series repeats while unused ones remain (a London smart-meter file of thousands of
    households gives every customer its own), and each reuse of a series is shifted in time by
    a seeded whole number of weeks in ``[-shift_weeks, shift_weeks]`` plus a number of steps
    within ``+-shift_hours`` (the same weekday and season, a different week and a jittered
    routine); shifts wrap around the end of the data.
  - ``"simbench"``: SimBench's grid-level aggregates (the ``lv_*`` and ``mv_*`` load sums of
    hundreds to thousands of customers), one per element, in a seeded order, shifted on reuse
    as above; ``N`` is not used (the aggregate already is many customers).

Sizing (``normalization``), applied to each element's series ``s_i`` (mean 1 over the data):

* ``"mean"``: element kW = ``scale * kW_i * s_i``: the snapshot is its average;
* ``"peak"``: ``s_i`` divided by its maximum: the snapshot is the element's own peak
  (OpenDSS's LoadShape convention);
* ``"coincident"``: one factor for the whole feeder, so that the total load peaks at ``scale``
  times the snapshot total: ``c = sum_i kW_i / max_t sum_i kW_i s_i(t)``. The snapshot is the
  feeder's coincident peak with the loads allocated in proportion to their kW, as a utility
  allocates a measured feeder peak to its transformers.

Reactive power follows the same series (constant power factor).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from jaxvvo.data.profiles import DataError, Profiles

__all__ = [
    "DEFAULT_LOADS",
    "DIVERSITY_SOURCES",
    "LOAD_CONSTRUCTIONS",
    "LOAD_NORMALIZATIONS",
    "LOAD_PRESETS",
    "LoadConstruction",
    "aggregate_profiles",
    "coincident_factor",
    "customer_counts",
    "load_construction",
]

LOAD_CONSTRUCTIONS = ("single", "aggregate")
DIVERSITY_SOURCES = ("customers", "simbench")
#: How load series are sized against the snapshot (see the module docstring).
LOAD_NORMALIZATIONS = ("mean", "peak", "coincident")
_AGGREGATE_PREFIXES = ("lv_", "mv_")


@dataclass(frozen=True)
class LoadConstruction:
    """How the loads of a case get their series (see the module docstring).

    Attributes:
      construction: ``"single"`` or ``"aggregate"``.
      normalization: ``"mean"``, ``"peak"`` or ``"coincident"``.
      scale: multiplies every load; ``None``: 1, except ``"single"`` under ``"mean"``, where
        it is the case's :data:`jaxvvo.data.DEFAULT_LOAD_SCALE` (0.5 on ``ieee13`` and
        ``ieee8500``).
      kw_per_customer: the diversified peak demand of one customer (kW), which sets how many
        customers an aggregate element holds.
      diversity: ``"customers"`` or ``"simbench"`` (aggregates only).
      max_customers: cap on customers per element (past a few hundred the mean is smooth).
      shift_weeks, shift_hours: the time shifts of a reused series.
    """

    construction: str = "aggregate"
    normalization: str = "coincident"
    scale: float | None = None
    kw_per_customer: float = 5.0
    diversity: str = "customers"
    max_customers: int = 500
    shift_weeks: int = 4
    shift_hours: float = 1.0

    def __post_init__(self):
        for field, value, allowed in (
            ("construction", self.construction, LOAD_CONSTRUCTIONS),
            ("normalization", self.normalization, LOAD_NORMALIZATIONS),
            ("diversity", self.diversity, DIVERSITY_SOURCES),
        ):
            if value not in allowed:
                raise ValueError(f"load {field} must be one of {list(allowed)}, got {value!r}")
        if not self.kw_per_customer > 0:
            raise ValueError(f"kw_per_customer must be > 0, got {self.kw_per_customer}")
        if self.max_customers < 1 or self.shift_weeks < 0 or self.shift_hours < 0:
            raise ValueError(
                f"need max_customers >= 1, shift_weeks >= 0, shift_hours >= 0; got "
                f"{self.max_customers}, {self.shift_weeks}, {self.shift_hours}"
            )
        if self.scale is not None and not self.scale > 0:
            raise ValueError(f"load scale must be > 0, got {self.scale}")

    def as_dict(self) -> dict:
        """The fields, JSON-able (what ``run.json`` stores)."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


#: Named constructions. ``single-mean`` is one customer per element at mean 1 times the case's
#: load scale; ``single-peak`` the same at peak 1; ``aggregate`` customers per element from the
#: class pools (5 kW each), sized to the feeder's coincident peak; ``aggregate-simbench`` the
#: same with SimBench's grid aggregates; ``aggregate-peak`` each aggregate at its own peak.
LOAD_PRESETS: dict[str, LoadConstruction] = {
    "single-mean": LoadConstruction(construction="single", normalization="mean"),
    "single-peak": LoadConstruction(construction="single", normalization="peak"),
    "aggregate": LoadConstruction(),
    "aggregate-simbench": LoadConstruction(diversity="simbench"),
    "aggregate-peak": LoadConstruction(normalization="peak"),
}
#: The construction :func:`jaxvvo.data.build_case_series` uses unless told otherwise
#: (chosen in docs/results/loads.md).
DEFAULT_LOADS = "aggregate"


def load_construction(loads: str | LoadConstruction | dict | None = None, **overrides):
    """A :class:`LoadConstruction` from a preset name, an instance, a dict of its fields
    (``run.json``'s), or ``None`` (:data:`DEFAULT_LOADS`); ``overrides`` that are not
    ``None`` replace fields."""
    if loads is None:
        loads = DEFAULT_LOADS
    if isinstance(loads, str):
        if loads not in LOAD_PRESETS:
            raise ValueError(f"unknown load construction {loads!r}; named: {list(LOAD_PRESETS)}")
        out = LOAD_PRESETS[loads]
    elif isinstance(loads, dict):
        unknown = set(loads) - set(LoadConstruction.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown load construction field(s) {sorted(unknown)}")
        out = LoadConstruction(**loads)
    elif isinstance(loads, LoadConstruction):
        out = loads
    else:
        raise TypeError(f"loads must be a name, a LoadConstruction or a dict, not {loads!r}")
    given = {k: v for k, v in overrides.items() if v is not None}
    return replace(out, **given) if given else out


def customer_counts(load_kw0, kw_per_customer: float, max_customers: int) -> np.ndarray:
    """[L] customers of each element: ``round(kW / kw_per_customer)`` in ``[1, max]``."""
    kw = np.abs(np.asarray(load_kw0, dtype=float))
    return np.clip(np.rint(kw / kw_per_customer), 1, max_customers).astype(np.int64)


def coincident_factor(series: np.ndarray, load_kw0) -> float:
    """``sum kW / max_t sum_i kW_i series[t, i]`` for [T, L] ``series`` (see the module
    docstring)."""
    kw = np.asarray(load_kw0, dtype=float)
    peak = (np.asarray(series) * kw).sum(axis=1).max()
    if not peak > 0:
        raise DataError(f"the total load never exceeds 0 (peak {peak:g} kW)")
    return float(kw.sum() / peak)


class _Walker:
    """One class's pool walked in a seeded order; a series' reuses come shifted."""

    def __init__(self, rng, names, unit, max_shift_weeks, max_shift_steps, week):
        self.rng, self.unit = rng, unit
        self.order = [names[i] for i in rng.permutation(len(names))]
        self.used = 0
        self.weeks, self.steps, self.week = max_shift_weeks, max_shift_steps, week

    def next(self) -> tuple[np.ndarray, str]:
        name = self.order[self.used % len(self.order)]
        reuse = self.used >= len(self.order)
        self.used += 1
        if not reuse:
            return self.unit[name], name
        w = int(self.rng.integers(-self.weeks, self.weeks + 1))
        d = int(self.rng.integers(-self.steps, self.steps + 1))
        shift = w * self.week + d
        return np.roll(self.unit[name], shift), f"{name}@{shift:+d}"


def aggregate_profiles(
    profiles: Profiles,
    load_kw0,
    loads: LoadConstruction,
    *,
    classes: Sequence[str],
    seed: int = 0,
    load_names: Sequence[str] | None = None,
) -> tuple[Profiles, list[str]]:
    """One aggregate series per load element (``loads.construction == "aggregate"``).

    Args:
      profiles: the customer series (their kinds name the class pools) and, for
        ``diversity="simbench"``, SimBench's aggregates (kind ``aggregate``).
      load_kw0: [L] snapshot kW.
      classes: [L] each element's customer class (a kind of ``profiles``), ignored under
        ``"simbench"``.
      seed: the walk's seed.
      load_names: names of the elements (default ``load<i>``): the series are named
        ``<load>:<N>`` (``N`` customers).

    Returns:
      ``(table, load_of)``: a :class:`Profiles` of the L aggregates (mean 1 each, kind
      ``load``, on ``profiles``' time axis) and each element's column name.
    """
    kw0 = np.asarray(load_kw0, dtype=float)
    n_loads = kw0.shape[0]
    names = list(load_names or (f"load{i}" for i in range(n_loads)))
    if len(names) != n_loads or len(classes) != n_loads:
        raise ValueError(f"{n_loads} loads, {len(names)} names, {len(classes)} classes")
    spd = profiles.steps_per_day
    week, steps = 7 * spd, round(loads.shift_hours * spd / 24.0)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 2]))

    def unit(name):
        y = profiles.column(name).astype(float)
        m = y.mean()
        if not m > 0:
            raise DataError(f"{profiles.source}: column {name!r} has mean {m:g}, not > 0")
        return y / m

    if loads.diversity == "simbench":
        pool = [
            n
            for n, k in zip(profiles.names, profiles.kinds, strict=True)
            if k == "aggregate" and n.startswith(_AGGREGATE_PREFIXES)
        ]
        if not pool:
            raise DataError(
                f"{profiles.source}: no SimBench grid aggregates (lv_*, mv_*) for "
                "diversity='simbench'; use diversity='customers'"
            )
        pools = {"aggregate": pool}
        classes = ["aggregate"] * n_loads
        counts = np.ones(n_loads, dtype=np.int64)
    else:
        pools = {}
        for n, k in zip(profiles.names, profiles.kinds, strict=True):
            pools.setdefault(k, []).append(n)
        missing = sorted({c for c in classes if not pools.get(c)})
        if missing:
            raise DataError(f"{profiles.source}: no customer series of class(es) {missing}")
        counts = customer_counts(kw0, loads.kw_per_customer, loads.max_customers)
    cache = {n: unit(n) for c in dict.fromkeys(classes) for n in pools[c]}
    walkers = {
        c: _Walker(rng, pools[c], cache, loads.shift_weeks, steps, week)
        for c in dict.fromkeys(classes)
    }
    columns = np.empty((profiles.values.shape[0], n_loads))
    for i in range(n_loads):
        total = np.zeros(profiles.values.shape[0])
        for _ in range(int(counts[i])):
            total += walkers[classes[i]].next()[0]
        columns[:, i] = total / counts[i]
    out_names = tuple(f"{names[i]}:{int(counts[i])}" for i in range(n_loads))
    table = Profiles(
        time=profiles.time,
        values=columns,
        names=out_names,
        kinds=("load",) * n_loads,
        source=f"{profiles.source} ({loads.diversity} aggregates)",
        repairs=profiles.repairs,
    )
    return table, list(out_names)
