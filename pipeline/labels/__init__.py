"""ETE and thermal-limit labels (paper §3.2): exhaustive search of (ω, δ) on the calibrated plant.

For each 20 Hz sample with environment (ρ from P_abs, T_env, RH; motor temperature T_m; bus voltage V) and
required thrust T_req, the label is

    (ω_opt, δ_opt) = argmax ETE = T/(V I)  subject to  T(ω, δ) = T_req,
                     I <= I_max, E + I R <= d_max V, M_tip <= M_max, δ in [δ_min, δ_max], not stalled,

evaluated by :func:`pipeline.physics.plant.steady_state` with the *calibrated* PlantParams. At T = T_req
maximising ETE is minimising the bus power V I, so the search is over one free dimension once the thrust
equality is imposed. The package follows the parts of the method:

- :mod:`.problem` — the problem's settings (:class:`~.problem.LabelConfig`, ``params.yaml labels``), its
  per-sample inputs (:class:`~.problem.LabelInputs`) and its output columns.
- :mod:`.table` — the surrogate: the rotor's coefficients depend only on (δ, M_tip, κ) with κ = ρ a c/μ (the
  tip Reynolds number per unit tip Mach: Re_tip = κ M_tip); they are tabulated once per vehicle from
  :func:`pipeline.physics.rotor.rotor_loads` of the calibrated rotor (collective step ``pitch_step_deg``,
  tip-Mach step ``mach_step``, ``n_kappa`` log-spaced κ nodes), saved by the label_table@<vehicle> stage.
- :mod:`.grid` — 1. *exhaustive grid*: for every sample and *every* δ of the grid the tip Mach with
  C_T M² = T_req/(ρ A a²) is solved on the table (fixed point M <- sqrt(τ/C_T(M)), bilinear in
  (M, log κ)); motor, ESC and limits are evaluated with the physics at those exact-thrust points and the
  least-power feasible δ is kept (numba kernel ``_grid_kernel``, tested against its numpy reference
  :func:`~.grid.grid_stage_reference`). Where no δ delivers T_req feasibly, the *max-thrust feasible*
  pair (:func:`~.grid.max_thrust_pair`): never a silent clamp.
- :mod:`.refine` — 2. *exact local refinement*: at that δ and its two grid neighbours ω is re-solved on the
  exact rotor (Newton on ln T(ln ω), then secant steps, until |T/T_req - 1| <= 1e-5), the parabola
  through the three exact powers gives a vertex that is evaluated too, and a feasibility boundary between
  them is bisected (``boundary_iter`` halvings) because constrained optima sit on it (numba kernel
  ``_refine_kernel``, tested against its numpy reference :func:`~.refine.refine_reference`).
- :mod:`.thermal` — the thermal-limit bound: I_thermal of every sample (:mod:`pipeline.labels.thermal_limit`),
  and the re-search under I <= min(I_rating, I_thermal) where the rating-limited optimum draws more.
- :mod:`.search` — a batch through grid, refinement, fallback and thermal bound; many batches in parallel.
- :mod:`.audit` — the optimality audit: a continuous optimizer independent of the grid re-checks labels.
- :mod:`.frame` — fused frame in, labeled frame out: T_req, thinning, unusable rows counted in the ledger,
  label metrics.
- :mod:`.run` — the stages: ``label@<campaign>`` (campaign -> labeled.parquet, ledger, metrics) and
  ``label_table@<vehicle>``.

The effective resolutions written to the metrics are the grid's δ step (``grid_ddelta_deg``), the speed
error the labels' final thrust residual implies, ω |T/T_req - 1|/(2 + s) (``grid_domega_rpm``, s the table's
d ln C_T/d ln M), and the width of the δ bracket left where the optimum sits on a feasibility boundary
(``boundary_bracket_deg``, Δδ/2^boundary_iter).

Required thrust: chamber, the load cell's ``thrust_n``; flight, T_req = (m (g + a_z) + D(v_z))/(n cos tilt)
(:func:`pipeline.physics.vehicle.thrust_required_per_rotor_n` with a_z = ``az_mps2`` of the EKF and the frame
drag D of :func:`pipeline.physics.vehicle.vertical_drag_n` at still air); the logs carry no attitude stream,
so tilt = 0 (stated in the label metrics). Labels use hover inflow (climb 0): the network does not observe
the climb rate, and the label is the quasi-steady optimum for the thrust the sample needs.

The package's ``__init__`` imports nothing: import from the module that holds a name.
"""
