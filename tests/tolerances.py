"""Every numeric tolerance the tests compare against, named for what it bounds.

A tolerance is the disagreement a test accepts between two computations that should agree, or
between a result and its exact value: rounding, a solver's convergence tolerance, a model's
approximation error. Two checks share a name only when they bound the same thing for the same
reason; equal numbers with different reasons keep different names. What is not a tolerance stays
in the tests: thresholds on learned or sampled scores (probe values, binomial and coverage
bands), quality and speed targets of a method, solver settings, physical limits.

Voltages in pu are magnitudes over the node's base; ``_RTOL`` is relative, ``_ATOL`` absolute;
a name ending in a unit (``_PU``, ``_KW``, ``_PCT``) is an absolute bound in that unit.
"""

# ------------------------------------------------------------------------ float64 rounding

#: Identities on values of order 1 that hold to an ulp or two (float64 eps 2.2e-16).
FLOAT64_ULP = 1e-15
#: Identities that hold to rounding on values of order 1 to 1e3: a few float64 ulps, a sum taken
#: in another order, one code path against another (bitwise equality passes too).
FLOAT64_EXACT = 1e-12
#: A power in kW or kvar (up to a few MW) against 0, its rating or a published total: rounding.
KW_ROUNDING = 1e-9
#: A sample fraction against a band of zero width (epsilon = 1 exactly): rounding of the mean.
FRACTION_ROUNDING = 1e-9
#: A VVR percentage from integer violation counts, computed two ways: rounding only.
VVR_PCT_ATOL = 1e-9
#: A peak-normalised case series' maximum against load_scale x snapshot kW: float64 products and
#: quotients of the profile (a few ulps), with margin.
SERIES_PEAK_RTOL = 1e-9
#: Residual of the by-hand branch-flow equations after fsolve at xtol=1e-12 (unit scale).
FSOLVE_RESIDUAL = 1e-12
#: A bus's base kV against the nominal 12.47 kV / sqrt(3): it identifies the voltage level only.
NOMINAL_KV_RTOL = 1e-3

# ---------------------------------------------------------------- float32-level agreement
# The agents' parameters are float32: their results are checked to float32 precision, whatever
# precision the test's side is computed in.

#: A float32-level value against the same formula elsewhere: a few ulps (float32 eps 1.2e-7).
FLOAT32_RTOL = 1e-6
#: Absolute companion of FLOAT32_RTOL for entries near zero: one float32 ulp at 1.
FLOAT32_ATOL = 1e-7
#: Float32-level results of reductions (matmuls, batch means, sums of logged terms) taken in
#: another order or by hand: the ulps grow with the reduction.
FLOAT32_ACCUM_RTOL = 1e-5
#: Absolute companion of FLOAT32_ACCUM_RTOL for entries near zero.
FLOAT32_ACCUM_ATOL = 1e-6
#: A pu voltage held in float32 (dataset columns, a float32 environment's info) against its
#: float64 value: float32 resolution near 1 pu is 1.2e-7.
FLOAT32_STORED_PU = 1e-6
#: The stand-in physics' float32 loss 1e-5 net_kw^2 against float64: net_kw is a difference of
#: kW sums (cancellation), squared.
STAND_IN_LOSS_RTOL = 1e-4
#: The squashed-Gaussian log-density (stable softplus Jacobian) against scipy's change of
#: variables, whose arctanh(q) loses digits as |q| -> 1.
LOG_DENSITY_RTOL = 1e-6
#: Training rewards vmapped over seeds against each seed's own run, first 400 steps: batched and
#: unbatched matmuls round differently (1e-16) and training amplifies it (2e-9 measured there).
SEEDS_VMAP_ATOL = 1e-7
#: The same over the first 10 steps, before the rounding difference has grown.
SEEDS_VMAP_FIRST_ATOL = 1e-13
#: Seeds sharded over D devices against the unsharded run (float64): each device vmaps S / D
#: seeds and XLA may round a batched matmul differently at another batch size (no reduction
#: crosses seeds). Measured: bit for bit on the sharding probe (120 steps); 8e-16 for float64
#: DDPG on TargetAction (120 steps), 6e-17 for robust DDPG on the 13-bus feeder (8 steps).
SHARDED_SEEDS_ATOL = 1e-12

# -------------------------------------------------------------------------------- conformal

#: Our EnbPI against MAPIE 1.6.0 given the same resamples: two ridge solves of the same
#: normal equations, then identical quantiles.
MAPIE_ATOL = 1e-9
#: Our ridge against scikit-learn's Ridge on the repeated rows: two solvers of one system.
SKLEARN_RIDGE_ATOL = 1e-10
#: Ridge from per-block sufficient statistics against the row-weighted fit, with offsets of 50
#: in X and 1e3 in Y: the statistics' sums cancel digits.
BLOCK_STATS_ATOL = 1e-9
#: EnbPI over a batch of series (vmapped, chunked) against one series at a time: batched
#: linear algebra rounds differently.
ENBPI_BATCH_ATOL = 1e-10

# ---------------------------------------------------------------------- OpenDSS vs OpenDSS

#: Two OpenDSS solutions of one circuit, both at Tolerance=1e-10 (max |dV|/Vbase per iteration).
OPENDSS_VS_OPENDSS_PU = 1e-9
#: Their losses, relative: what OPENDSS_VS_OPENDSS_PU allows, through the branch currents.
OPENDSS_VS_OPENDSS_LOSS_RTOL = 1e-8
#: Source + PV = load + loss within one OpenDSS solution, from element powers at 1e-10.
OPENDSS_POWER_BALANCE_RTOL = 1e-8
#: The ganged IEEE 13 regulator against the feeder's three single-phase units at the same tap:
#: two circuits solved at 1e-10 whose iterations stop at different points.
GANGED_REGULATOR_PU = 1e-8
#: The loss of a scenario OpenDSS solves again from another starting point (warm start, or the
#: controller's own path), and a reward computed from it: both solves at Tolerance=1e-10.
OPENDSS_RESOLVE_LOSS_RTOL = 1e-9
#: Our controlled solve against the official feeder's solution, which it solves at OpenDSS's
#: default Tolerance=1e-4.
OFFICIAL_SOLUTION_PU = 2e-4
#: The built-in IEEE 13 table against the official DSS file at the same taps, both solved at
#: Tolerance=1e-12.
BUILTIN_VS_OFFICIAL_PU = 1e-8

# -------------------------------------------------------------- JAX power flow vs OpenDSS

#: The JAX power flow (float64) against OpenDSS at Tolerance=1e-10: the surrogate's accuracy
#: goal (crosscheck's TOLERANCES["float64"]); ~4e-9 pu measured on the 13-node feeder.
SURROGATE_PU = 1e-6
#: Its relative loss error: the same goal; ~4e-8 measured on the 13-node feeder.
SURROGATE_LOSS_RTOL = 1e-6
#: SURROGATE_LOSS_RTOL in a loss-error percentage (a difference of two judges' percentages).
SURROGATE_LOSS_PCT = 1e-4
#: Absolute part of the two backends' reward comparison, for rewards near zero (the relative
#: part is SURROGATE_LOSS_RTOL: the loss cost is the reward's only continuous term).
SURROGATE_REWARD_ATOL = 1e-6
#: The JAX power flow in float32 against OpenDSS (crosscheck's TOLERANCES["float32"] voltage).
SURROGATE_F32_PU = 1e-5
#: Source kW and reactive loss against OpenDSS, as a fraction of the load scale (source power
#: itself can be near zero under reverse flow).
SURROGATE_SOURCE_SCALED = 1e-6
#: KCL mismatch on the surrogate's voltages as a fraction of the largest load current (1e-7 at
#: worst, at the 123-bus floating delta-delta secondary).
KCL_SCALED = 1e-6
#: Power balance (source + generation = load + loss) evaluated on the surrogate's own voltages.
SURROGATE_BALANCE_RTOL = 1e-9
#: Dense and sweep kernels at tol=1e-12 against each other: voltages.
KERNELS_PU = 1e-6
#: Dense and sweep kernels at tol=1e-12 against each other: losses, relative.
KERNELS_LOSS_RTOL = 1e-10
#: One scenario solved alone against the same scenario inside a vmapped or chunked batch.
SURROGATE_VMAP_PU = 1e-9
#: A warm-started solve against the cold one at tol=1e-12: the two stop at different iterates
#: of the same fixed point, each within the tolerance of it (times the contraction's factor).
WARM_START_PU = 1e-9
#: Their relative loss difference, for the same reason.
WARM_START_LOSS_RTOL = 1e-8
#: The implicit gradient of a warm-started solve against the cold one's (tol=1e-12): both are
#: the fixed point's, taken at voltages a tolerance apart.
WARM_START_GRAD_RTOL = 1e-6
#: The float32 environment warm-started against the same steps from no load (tol=1e-5 pu):
#: rewards, relative; both solves stop within the tolerance of the same fixed point.
WARM_START_ENV_REWARD_RTOL = 1e-4
#: Their monitored voltages (pu): the surrogate's float32 tolerance, twice.
WARM_START_ENV_PU = 2e-5
#: OpenDSS against the test's sparse-LU reference, which itself sits at ~1e-9 on the stiff
#: 13-bus source.
REFERENCE_LU_PU = 5e-8
#: Admittances extracted from OpenDSS against OpenDSS's own primitive matrices and ratings.
EXTRACT_RTOL = 1e-9
#: Autodiff gradients of the power flow (tol=1e-13) against central finite differences.
FD_RTOL = 1e-5
#: Absolute companion of FD_RTOL for near-zero derivatives.
FD_ATOL = 1e-9
#: The load-model factor kappa just below and just above a regime edge (1e-12 apart).
KAPPA_CONTINUITY_RTOL = 1e-9
#: A load model's current against Load.pas's formulas written out: the same float64 products
#: in another order (a few ulps).
LOAD_MODEL_RTOL = 1e-12
#: The JAX power flow at tol=1e-12 against OpenDSS in every load-model regime: voltages.
REGIME_PU = 1e-8
#: The same: loss, relative.
REGIME_LOSS_RTOL = 1e-7
#: The same: source kW, relative.
REGIME_SOURCE_RTOL = 1e-8

# ------------------------------------------------------------------------------------ MICP

#: Clarabel's default 1e-8 feasibility and optimality tolerances on a problem of unit scale.
CLARABEL_TOL = 1e-7
#: Absolute part (kvar) of the inverter-limit check, for limits near zero.
CLARABEL_KVAR_ATOL = 1e-6
#: Source power = load - PV + loss of a conic solution, in kW (CLARABEL_TOL on MW values).
MICP_POWER_BALANCE_KW = 1e-5
#: Rounding slack on solvers' reported objectives, bounds and gaps compared with each other or
#: with their target.
SOLVER_ROUNDING = 1e-9
#: SCIP's relative gap target (SolverOptions.mip_gap).
SCIP_GAP_TARGET = 1e-4
#: SCIP's objective against the enumerated optimum: twice SCIP_GAP_TARGET.
SCIP_OBJECTIVE_RTOL = 2e-4
#: Relative cone gap of a relaxation that is exact (tiny and balanced feeders): solver tolerance.
CONE_GAP_EXACT = 1e-6
#: Relative cone gap of the exact hard-limit solution on the built-in IEEE 13 case.
CONE_GAP_IEEE13 = 1e-5
#: Relative cone gap of relax-round-fix's solution on IEEE 123.
CONE_GAP_IEEE123 = 1e-4
#: The step's own cone_tol (SolverOptions default): a kept answer counts as exact below it.
CONE_TOL = 1e-3
#: Loss the slack cones add (kW) on the balanced feeder: the relaxation is exact there.
FAKE_LOSS_BALANCED_KW = 1e-4
#: Loss the slack cones add (kW) on the built-in IEEE 13 case.
FAKE_LOSS_IEEE13_KW = 1e-3
#: A transposed line's positive-sequence impedance against its defining r1, x1: float64 through
#: OpenDSS's units and the sequence transform.
POSITIVE_SEQUENCE_RTOL = 1e-9
#: The balanced feeder's model voltages against OpenDSS; the residual is the regulator
#: impedance's tap^2 scaling, which the model leaves out.
BALANCED_MODEL_PU = 1e-5
#: The balanced feeder's model loss against OpenDSS, relative.
BALANCED_MODEL_LOSS_RTOL = 1e-4
#: OpenDSS's verdict on the balanced feeder's MICP decision: loss error in percent (1e-3).
BALANCED_VERDICT_LOSS_PCT = 0.1
#: The same verdict: the largest voltage error.
BALANCED_VERDICT_PU = 1e-4
#: LinDist3Flow's voltage error on the built-in IEEE 13 case (measured 2.5e-3).
IEEE13_MODEL_PU = 4e-3
#: The same with phase ratios calibrated from OpenDSS (measured 6.1e-4).
IEEE13_CALIBRATED_PU = 1.5e-3
#: The model's loss against OpenDSS's on the built-in IEEE 13 case's test steps (percent): a
#: sanity bound on LinDist3Flow's loss.
IEEE13_VERDICT_LOSS_PCT = 25
#: LinDist3Flow's voltage error on IEEE 123 away from bus 610 (measured 1.2e-3).
IEEE123_MODEL_PU = 3e-3
#: The same at bus 610, the floating delta-delta secondary (measured 3.0e-2).
IEEE123_610_PU = 5e-2
#: The model's voltage error on IEEE 8500 at its split-phase equivalents (measured 5.5e-4).
IEEE8500_MODEL_PU = 1.5e-3
#: The model's loss error on IEEE 8500, relative (measured -1.6 %).
IEEE8500_LOSS_RTOL = 0.03

#: The physics adversary's objective (soft maximum of the voltage excess, pu) against central
#: differences of 0.3 kW along a random direction of the injections (solves at 1e-13 pu): the
#: soft maximum's curvature (tau 0.005 pu) leaves an O(h^2) error of ~1.5e-5 relative.
ADVERSARY_FD_RTOL = 1e-4
