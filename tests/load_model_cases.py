"""Small OpenDSS circuits of our own for the load-model and arrangement tests: every load
model in wye and delta, 1-, 2- and 3-phase, and a direct transcription of ``Load.pas``'s
per-phase currents (no table, nothing shared with the solver).

``LOAD_MODELS_FEEDER`` is formatted with the source's per-unit voltage ``pu``; 0.45 to 1.09
pushes every load through every regime (below Vlowpu, Vlowpu..Vminpu, band, above Vmaxpu).
"""

import numpy as np

#: Every load model, connection and phase count on one 416 V bus behind a 500 kVA unit;
#: LoadMult 0.8 so the fixed-Q models (6, 7) show their kvar without the multiplier.
LOAD_MODELS_FEEDER = """Clear
New Circuit.loadmodels basekv=12.47 pu={pu} phases=3 bus1=src MVAsc3=2000 MVAsc1=1800
New Transformer.t1 phases=3 windings=2 buses=[src lv] conns=[delta wye] kvs=[12.47 0.416]
~ kvas=[500 500] xhl=4 %loadloss=1
New Line.l1 bus1=lv bus2=b1 phases=3 r1=0.02 x1=0.04 r0=0.06 x0=0.12 c1=0 c0=0 length=1
New Line.l2 bus1=b1 bus2=b2 phases=3 r1=0.03 x1=0.03 r0=0.09 x0=0.09 c1=0 c0=0 length=1
New Load.m3y bus1=b1.1 phases=1 conn=wye kV=0.240 kW=20 kvar=12 model=3
New Load.m3d bus1=b1 phases=3 conn=delta kV=0.416 kW=30 kvar=15 model=3 vminpu=0.9
New Load.m4y bus1=b1 phases=3 conn=wye kV=0.416 kW=40 kvar=20 model=4
New Load.m4e bus1=b2.2 phases=1 conn=wye kV=0.240 kW=15 kvar=9 model=4 cvrwatts=0.8 cvrvars=3
New Load.m4d bus1=b2.1.3 phases=1 conn=delta kV=0.416 kW=12 kvar=6 model=4 cvrwatts=2 cvrvars=2.5
New Load.m6y bus1=b2.3 phases=1 conn=wye kV=0.240 kW=10 kvar=6 model=6
New Load.m6d bus1=b2 phases=3 conn=delta kV=0.416 kW=25 kvar=10 model=6 status=fixed
New Load.m7y bus1=b1.1.2 phases=2 conn=wye kV=0.416 kW=18 kvar=8 model=7
New Load.m7d bus1=b2.2.3 phases=1 conn=delta kV=0.416 kW=14 kvar=7 model=7 vmaxpu=1.03
New Load.m8y bus1=b2 phases=3 conn=wye kV=0.416 kW=30 kvar=14 model=8
~ zipv=[0.3 0.3 0.4 0.2 0.5 0.3 0.0]
New Load.m8c bus1=b1.3 phases=1 conn=wye kV=0.240 kW=16 kvar=7 model=8 vlowpu=0.1
~ zipv=[0.5 0.2 0.3 0.6 0.1 0.3 0.42]
New Load.m8d bus1=b1 phases=3 conn=delta kV=0.416 kW=20 kvar=9 model=8
~ zipv=[0.1 0.6 0.3 0.4 0.4 0.2 0.3]
New Load.m1 bus1=b2.1 phases=1 conn=wye kV=0.240 kW=10 kvar=4 model=1
Set VoltageBases=[12.47, 0.416]
CalcVoltageBases
Set LoadMult=0.8
"""


def load_pas_current(
    model,
    v,
    w,
    var,
    vbase,
    *,
    vmin=0.95,
    vmax=1.05,
    vlow=0.5,
    cvr=(1.0, 2.0),
    zipv=None,
    var_base=None,
):
    """One phase's current (A) as ``Load.pas`` computes it at voltage ``v`` (complex, V).

    ``w``, ``var``: WNominal and varNominal (W, var, with the multiplier); ``var_base``: the
    kvar without it (models 6, 7; default ``var``).
    """
    var_base = var if var_base is None else var_base
    vmag = abs(v)
    yeq = complex(w, -var) / vbase**2
    yeq95 = yeq / vmin**2
    yeq105 = yeq / vmax**2
    yeq105i = yeq / vmax
    vl, v95, v105 = vlow * vbase, vmin * vbase, vmax * vbase
    ilow, i95, ibase = yeq * vl, yeq95 * v95, yeq * vbase
    m95 = (i95 - ilow) / (v95 - vl)
    m95i = (ibase - ilow) / (v95 - vl)
    interp = (ilow + m95 * (vmag - vl)) / vmag
    interp_i = (ilow + m95i * (vmag - vl)) / vmag
    yqfixed = -var_base / vbase**2
    if vmag <= vl or model == 2:
        return yeq * v
    if model == 5:
        if vmag <= v95:
            return interp_i * v
        if vmag > v105:
            return yeq105i * v
        return np.conj(complex(w, var) / (v / vmag * vbase))
    if model in (6, 7):
        if vmag <= v95:
            return complex(yeq95.real, yqfixed) * v
        if vmag > v105:
            return complex(yeq105.real, yqfixed) * v
        if model == 6:
            return np.conj(complex(w, var_base) / v)
        return np.conj(w / v) + complex(0.0, yqfixed) * v
    if model == 8:
        z = zipv
        if vmag <= v95:
            cz = complex(yeq.real * z[0], yeq.imag * z[3])
            cp = complex(interp.real * z[2], interp.imag * z[5])
            ci = complex(interp_i.real * z[1], interp_i.imag * z[4])
            cur = (cz + ci + cp) * v
        elif vmag > v105:
            cz = complex(yeq.real * z[0], yeq.imag * z[3])
            cp = complex(yeq105.real * z[2], yeq105.imag * z[5])
            ci = complex(yeq105i.real * z[1], yeq105i.imag * z[4])
            cur = (cz + ci + cp) * v
        else:
            cz = complex(yeq.real * z[0], yeq.imag * z[3]) * v
            ci = np.conj(complex(w * z[1], var * z[4]) / (v / vmag * vbase))
            cp = np.conj(complex(w * z[2], var * z[5]) / v)
            cur = cz + ci + cp
        if z[6] > 0:
            vx = 500.0 * (vmag / vbase - z[6])
            cur = cur * 0.5 * (1.0 + np.tanh(vx))
        return cur
    if vmag <= v95:
        return interp * v
    if vmag > v105:
        return yeq105 * v
    if model == 1:
        return np.conj(complex(w, var) / v)
    if model == 3:
        return np.conj(w / v) + complex(0.0, yeq.imag) * v
    if model == 4:
        ratio = vmag / vbase
        cur = np.conj(w * ratio ** cvr[0] / v)
        if cvr[1] == 2.0:
            return cur + complex(0.0, yeq.imag) * v
        return cur + np.conj(complex(0.0, var * ratio ** cvr[1]) / v)
    raise ValueError(f"model {model}")
