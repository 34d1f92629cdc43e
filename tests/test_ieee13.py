"""The built-in IEEE 13-node table against itself, the published totals and the official file."""

from __future__ import annotations

import pytest
from tolerances import BUILTIN_VS_OFFICIAL_PU, FLOAT64_EXACT, KW_ROUNDING

from jaxvvo.grid import ieee13
from jaxvvo.grid.feeders import KNOWN_FEEDERS, feeders_folder, resolve_feeder
from jaxvvo.grid.opendss import new_engine

REGULATORS = ("reg1", "reg2", "reg3")
BUSES = {
    "sourcebus",
    "650",
    "rg60",
    "632",
    "633",
    "634",
    "645",
    "646",
    "670",
    "671",
    "680",
    "684",
    "611",
    "652",
    "692",
    "675",
}
#: Kersting's published tap positions (A 10, B 8, C 11), as ratios of 0.00625 pu steps.
PUBLISHED_TAPS = {"reg1": 1.0625, "reg2": 1.05, "reg3": 1.06875}


def _engine(commands):
    dss = new_engine()
    for command in commands:
        dss.Text.Command(command)
    return dss


def _builtin():
    return _engine(resolve_feeder("builtin:ieee13").commands())


def _official():
    folder = feeders_folder()
    if folder is None:
        pytest.skip("JAXVVO_FEEDERS is not set: no official IEEE 13-node file to compare with")
    master = folder / KNOWN_FEEDERS["ieee13"]
    assert master.is_file(), f"JAXVVO_FEEDERS={folder} has no {KNOWN_FEEDERS['ieee13']}"
    return _engine(("Clear", f'Compile "{master}"'))


def _taps(dss) -> dict[str, float]:
    out = {}
    for name in REGULATORS:
        dss.Transformers.Name(name)
        dss.Transformers.Wdg(2)
        out[name] = dss.Transformers.Tap()
    return out


def _vpu(dss) -> dict[str, float]:
    names = [n.lower() for n in dss.Circuit.AllNodeNames()]
    values = dss.Circuit.AllBusMagPu()
    assert len(names) == len(values)
    return dict(zip(names, values, strict=True))


def _solve_at(dss, taps: dict[str, float]) -> None:
    for name, tap in taps.items():
        dss.Transformers.Name(name)
        dss.Transformers.Wdg(2)
        dss.Transformers.Tap(tap)
    dss.Text.Command("Set ControlMode=OFF")
    dss.Text.Command("Set Tolerance=1e-12 MaxIterations=100")
    dss.Solution.Solve()
    assert dss.Solution.Converged()


def _loads(dss) -> dict[str, tuple]:
    out = {}
    i = dss.Loads.First()
    while i:
        bus = dss.CktElement.BusNames()[0].lower()
        out[dss.Loads.Name().lower()] = (
            dss.Loads.kW(),
            dss.Loads.kvar(),
            dss.Loads.Model(),
            dss.Loads.IsDelta(),
            dss.Loads.kV(),
            bus,
            dss.CktElement.NumPhases(),
        )
        i = dss.Loads.Next()
    return out


@pytest.fixture(scope="module")
def builtin():
    return _builtin()


# ----------------------------------------------------------------- no file needed


def test_commands_are_plain_and_leave_clear_to_the_caller():
    cmds = ieee13.dss_commands()
    assert isinstance(cmds, tuple) and all(isinstance(c, str) for c in cmds)
    assert all(c.strip().lower() != "clear" for c in cmds)
    assert cmds[-1] == "Solve"
    assert resolve_feeder("builtin:ieee13").commands() == ("Clear", *cmds)


def test_builtin_compiles_and_converges(builtin):
    assert builtin.Solution.Converged()
    assert builtin.Circuit.NumBuses() == 16
    assert builtin.Circuit.NumNodes() == 41
    assert set(builtin.Circuit.AllBusNames()) == BUSES
    vpu = _vpu(builtin)
    assert abs(vpu["650.1"] - 1.0001) < 1e-3  # near-ideal substation transformer
    assert all(0.95 < v < 1.07 for v in vpu.values())


def test_total_load_is_the_published_one(builtin):
    assert ieee13.total_load() == (3466.0, 2102.0)
    loads = _loads(builtin)
    assert len(loads) == 15
    assert sum(v[0] for v in loads.values()) == pytest.approx(3466.0, abs=KW_ROUNDING)
    assert sum(v[1] for v in loads.values()) == pytest.approx(2102.0, abs=KW_ROUNDING)


def test_spot_load_totals_per_phase_are_the_published_ones():
    kw = [sum(x.kw[i] for x in ieee13.SPOT_LOADS) for i in range(3)]
    kvar = [sum(x.kvar[i] for x in ieee13.SPOT_LOADS) for i in range(3)]
    assert kw == [1158.0, 973.0, 1135.0]
    assert kvar == [606.0, 627.0, 753.0]


def test_regulators_as_specified(builtin):
    dss = builtin
    i = dss.RegControls.First()
    seen = []
    while i:
        seen.append(dss.RegControls.Name().lower())
        assert dss.RegControls.Winding() == 2
        assert dss.RegControls.ForwardVreg() == 122
        assert dss.RegControls.ForwardBand() == 2
        assert dss.RegControls.PTRatio() == 20
        assert dss.RegControls.CTPrimary() == 700
        assert (dss.RegControls.ForwardR(), dss.RegControls.ForwardX()) == (3, 9)
        i = dss.RegControls.Next()
    assert seen == list(REGULATORS)


# ----------------------------------------------------------------- against the official file


@pytest.fixture(scope="module")
def official():
    return _official()


@pytest.mark.feeders
def test_same_elements_as_official(builtin, official):
    assert set(builtin.Circuit.AllElementNames()) == set(official.Circuit.AllElementNames())
    assert set(builtin.Circuit.AllBusNames()) == set(official.Circuit.AllBusNames())


@pytest.mark.feeders
def test_controlled_solve_settles_on_the_official_taps(builtin, official):
    assert official.Solution.Converged() and builtin.Solution.Converged()
    ours, theirs = _taps(builtin), _taps(official)
    assert ours == pytest.approx(theirs, abs=FLOAT64_EXACT), (ours, theirs)


@pytest.mark.feeders
@pytest.mark.parametrize("taps", ["official", "published"])
def test_voltages_match_official_by_node(taps):
    ours, theirs = _builtin(), _official()
    settled = _taps(theirs) if taps == "official" else PUBLISHED_TAPS
    _solve_at(ours, settled)
    _solve_at(theirs, settled)
    v_ours, v_theirs = _vpu(ours), _vpu(theirs)
    assert set(v_ours) == set(v_theirs)
    assert len(v_ours) == 41
    worst = max(abs(v_ours[n] - v_theirs[n]) for n in v_theirs)
    assert worst <= BUILTIN_VS_OFFICIAL_PU, f"max |dV| = {worst:.3e} pu at taps {settled}"


@pytest.mark.feeders
def test_loads_match_official_by_name(builtin, official):
    ours, theirs = _loads(builtin), _loads(official)
    assert set(ours) == set(theirs)
    for name, (kw, kvar, model, delta, kv, bus, phases) in theirs.items():
        assert ours[name][:2] == pytest.approx((kw, kvar), abs=FLOAT64_EXACT), name
        assert ours[name][2:4] == (model, delta), name
        assert ours[name][4] == pytest.approx(kv, abs=FLOAT64_EXACT), name
        assert ours[name][5:] == (bus, phases), name
