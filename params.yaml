# Parameters of every stage. Each top-level section belongs to one stage (see docs/CONTRACTS.md).
seed: 389

# The embedded default: a physics-based simulator writes raw campaigns under data/raw/sim/.
simulation:
  scale: 1.0            # multiplies the data: flights per site x scale, chamber hold/heat/cool times x scale
  workers: 2            # worker processes (results do not depend on it)
  vehicle: haarn-hex-50kg   # the simulated vehicle: one production unit drawn from its file's unit_to_unit spread
  sim_rate_hz: 100      # plant.step rate of flights
  truth_rate_hz: 50     # rate of data/truth/<id>/truth.parquet for flights
  epoch_utc: "2025-06-02T08:00:00Z"   # FC clock of the first flight (campaign day from the id)
  rates_hz: {baro: 50, gps: 10, esc: 50, battery: 10, ambient: 5, motor_temp: 10, pitch: 20, command: 20}
  clocks: {offset_ms: 40, drift_ppm: 40, jitter_us: 200, latency_ms: 3, latency_jitter_ms: 1.5,
           spike_prob: 0.003, spike_ms: 30}
  sensors: {}           # overrides of the error models in pipeline/sim/sensors.py, e.g. {gps: {hdop_median: 1.3}}
  campaigns:
    chamber_env:
      kind: chamber
      protocol: sweep
      description: "static (pitch x thrust) points at -25..20 C x 100..50 kPa, 3 repeats, speed steps"
      temps_c: [-25, -10, 0, 10, 20]        # down to -25 C: the 5500 m ISA air (-20.8 C) is inside the data
      pressures_kpa: [100, 90, 80, 70, 60, 50]
      thrust_n: [30, 50, 70, 90, 110, 130]   # up to the max-load regime (infeasible points are skipped)
      pitch_deg: [6, 9, 12, 15, 18]
      hold_s: 10
      repeats: 3
      rate_hz: 20
    chamber_thermal:
      kind: chamber
      protocol: thermal
      description: "thermal transients: heat at ~65 A motor current, then cool, at five densities"
      conditions: [[20, 100], [10, 80], [0, 70], [-10, 60], [5, 50], [-25, 50]]
      heat_s: 360
      cool_s: 150
      repeats: 3
      rate_hz: 20
    flight_2000m:
      kind: flight
      description: "hover, climb, heavy-load transport and gusts at 2000 m"
      site: {name: Qinling-2000, alt_m: 2000.0, lat_deg: 33.95, lon_deg: 108.30}
      mass_kg: 30.0
      flights: 3
    flight_3000m:
      kind: flight
      description: "hover, climb, heavy-load transport and gusts at 3000 m"
      site: &site_qinling_3000 {name: Qinling-3000, alt_m: 3000.0, lat_deg: 33.96, lon_deg: 107.77}
      mass_kg: 40.0
      flights: 3
    flight_4000m:
      kind: flight
      description: "hover, climb, heavy-load transport and gusts at 4000 m"
      site: {name: Qinling-4000, alt_m: 4000.0, lat_deg: 33.99, lon_deg: 107.76}
      mass_kg: 50.0
      flights: 3
    flight_4500m:
      kind: flight
      description: "hover, climb, heavy-load transport and gusts at 4500 m"
      site: {name: Qinling-4500, alt_m: 4500.0, lat_deg: 34.00, lon_deg: 107.75}
      mass_kg: 50.0
      flights: 3
    # Stress campaign for the clock alignment (issue 14): one short flight whose clocks carry every fault.
    flight_clockfault:
      kind: flight
      description: "one short flight at 3000 m with clock faults on every sensor stream (alignment stress test)"
      site: {<<: *site_qinling_3000}   # a copy (YAML merge key), not a shared object: overriding one leaves the other
      mass_kg: 40.0
      flights: 1
      soc_start: [0.90, 0.92]
      soc_stop: 0.55
      max_duration_s: 180.0
      clock_faults:
        baro: {steps_ms: [[60, 2.0], [150, -1.0]], drift_ramp_ppm: 20.0}
        gps: {drop_frac: 0.3, resets_s: [120]}
        esc: {congestion_bursts: 2, congestion_s: 8.0, early_outliers: 50, late_outliers: 50}
        battery: {stamp_noise_ms: 0.5, latency_floor_ms: 25.0}
        ambient: {drop_frac: 0.5}
        motor_temp: {steps_ms: [[100, 4.0]], stamp_noise_ms: 0.1}
        pitch: {stamp_noise_ms: 2.0}
    # Envelope coverage (issue 11): the evaluation flies 50 kg from 0 to 5500 m.
    flight_0000m:
      kind: flight
      description: "hover, climb, heavy-load transport and gusts near sea level (envelope coverage)"
      site: {name: Lowland-0, alt_m: 0.0, lat_deg: 34.26, lon_deg: 108.94}
      mass_kg: 50.0
      flights: 2
    flight_1000m:
      kind: flight
      description: "hover, climb, heavy-load transport and gusts at 1000 m (envelope coverage)"
      site: {name: Qinling-1000, alt_m: 1000.0, lat_deg: 33.90, lon_deg: 108.40}
      mass_kg: 50.0
      flights: 2
    flight_5500m:
      kind: flight
      description: "hover, climb, heavy-load transport and gusts at 5500 m (envelope coverage)"
      site: {name: Qinling-5500, alt_m: 5500.0, lat_deg: 34.02, lon_deg: 107.74}
      mass_kg: 50.0
      flights: 2

# Vehicles (issue 12): each is a file of datasheet values with units and sources (docs/vehicles.md); the calibrate
# stage is a foreach over them, fitting each one from the chamber campaigns that name it (campaigns.<id>.vehicle).
# `haarn vehicle new NAME --from haarn-hex-50kg` scaffolds and registers one.
vehicles:
  haarn-hex-50kg: {file: vehicles/haarn-hex-50kg.yaml}
  rcbenchmark-1520: {file: vehicles/rcbenchmark-1520.yaml}   # the real stand unit of ../shared/data/real (docs/vehicles.md)

# Every campaign the pipeline ingests, keyed by id. `haarn campaign add` appends real ones here.
campaigns:
  chamber_env: {kind: chamber, raw: data/raw/sim/chamber_env, vehicle: haarn-hex-50kg}
  chamber_thermal: {kind: chamber, raw: data/raw/sim/chamber_thermal, vehicle: haarn-hex-50kg}
  flight_2000m: {kind: flight, raw: data/raw/sim/flight_2000m, vehicle: haarn-hex-50kg}
  flight_3000m: {kind: flight, raw: data/raw/sim/flight_3000m, vehicle: haarn-hex-50kg}
  flight_4000m: {kind: flight, raw: data/raw/sim/flight_4000m, vehicle: haarn-hex-50kg}
  flight_4500m: {kind: flight, raw: data/raw/sim/flight_4500m, vehicle: haarn-hex-50kg}
  flight_clockfault: {kind: flight, raw: data/raw/sim/flight_clockfault, vehicle: haarn-hex-50kg}
  flight_0000m: {kind: flight, raw: data/raw/sim/flight_0000m, vehicle: haarn-hex-50kg}
  flight_1000m: {kind: flight, raw: data/raw/sim/flight_1000m, vehicle: haarn-hex-50kg}
  flight_5500m: {kind: flight, raw: data/raw/sim/flight_5500m, vehicle: haarn-hex-50kg}

# Clock alignment and 20 Hz resampling (pipeline/prep/align.py, pipeline/prep/resample.py).
align:
  # Link latency floor L0 per stream (not identifiable from publish/log stamps; subtracted after the
  # lower-envelope fit). Declared: the simulated telemetry links' floor is simulation.clocks.latency_ms,
  # the FC's own command messages 0.05 ms. Real campaigns: set campaigns.<id>.align.latency_floor_ms.
  latency_floor_ms: {default: 3.0, command: 0.05}
  block_size: 25          # messages per block of the block-minimum robust reference
  jump_min_ms: 0.5        # smallest clock step searched for (the residuals' noise floor raises it; reported)
  outlier_min_ms: 2.0     # a latency this far below the envelope is a late stamp (latency test)
  grid_outlier_min_ms: 1.0  # a stamp this far off its sampling grid (and beyond grid_outlier_k·σ_grid) is corrupt
  grid_outlier_k: 5.0
  stamp_check_max_ms: 1.5   # a channel whose stamps cannot be checked to this (no grid, noisy grid) is at best degraded
  max_latency_ms: 500.0   # ... or this far above it
  goal_ms: 1.0            # verdict: truth-free p99 bound <= goal ok, <= failed_ms degraded, else failed
  failed_ms: 3.0
  label_if_failed: false  # the label stage skips a campaign whose alignment verdict is failed
  rate_hz: 20.0
  max_gap_s: {default: 0.5, battery: 1.0, ambient: 1.0}
  gap_factor: 2.5         # max gap is at least this many median sample intervals
  aa_cutoff_hz: 8.0       # zero-phase Butterworth anti-aliasing of streams faster than 20 Hz
  aa_order: 4
  required_streams: [baro, stand]
# Quality filters (pipeline/prep/filters.py). Paper: SOC 70 +- 5 %, HDOP < 2.0.
filters:
  soc_center_pct: 70.0
  soc_halfwidth_pct: 5.0
  hdop_max: 2.0
  gps_min_fix: 3
  ranges: {}              # overrides of filters.DEFAULT_RANGES: {column: [lo, hi]} or {stream.column: [lo, hi]}
# The paper's EKF (pipeline/prep/fusion.py). bias_mode: state (4 states, baro bias tracked) | calibrated (3).
fusion:
  bias_mode: state
  sigma_baro_m: 0.35
  sigma_gps0_m: 10.0      # sigma_gps = sigma_gps0 * HDOP (inflated: 20 Hz ticks repeat correlated fixes)
  gate_sigma_gps0_m: 1.5  # per-fix GPS noise of the innovation gate
  gate_chi2: 9.0
  gate_reset_s: 10.0
  q_h_m2ps: 1.0e-4
  q_v_m2ps3: 0.01
  q_a_m2ps5: 0.5
  q_b_m2ps: 1.0e-3
  reset_gap_s: 1.0
  bias_init_s: 30.0
calibrate:                     # pipeline/calibration/fit.py: bounded robust least squares on chamber data
  max_rows: 4000               # steady rows per rotor/motor fit (seeded subsample)
  steady_window: 21            # samples (~1 s) over which omega and pitch must hold still
  steady_rpm_frac: 0.01
  steady_pitch_deg: 0.3
  thermal_dt_s: 0.5            # step of the thermal-transient integration
  loss: soft_l1
labels:                        # pipeline/labels/ + thermal_limit.py
  pitch_step_deg: 0.1          # exhaustive collective grid (the issue: <= 0.1 deg)
  mach_step: 0.002             # rotor-table step in tip Mach (~4.5 rpm); exact refinement follows
  n_kappa: 10
  thrust_tol_frac: 0.005       # a label delivers T_req within 0.5 % (it reaches < 1e-4)
  chunk: 1000
  workers: 2                   # threads of the label search (the labels do not depend on it)
  audit_samples: 20            # labels per campaign re-checked by a continuous optimizer
  thin_chamber: 10             # label every 10th chamber tick (a held point's 20 Hz neighbours are near-duplicates)
  thin_flight: 1
  thermal:
    t_max_safe_c: 90.0         # T_max,safe on the motor surface (paper 5.4)
    margin_c: 5.0              # I_limit keeps this headroom; I_safe (loss) uses none
    horizon_s: 600.0
    i_min_a: 5.0
    i_max_a: null              # null: the motor's continuous rating
dataset:                       # pipeline/learn/dataset.py: split by session, never by rows
  proportions: [10000, 1000, 1000]   # train : val : test (the paper's 10,000 : 2,000)
  min_sessions_per_stratum: 12 # campaigns with fewer sessions are pooled by kind before splitting
  drop_infeasible: false       # infeasible labels keep the max-thrust pair as target
  vehicles: [haarn-hex-50kg]   # the data set takes these vehicles' labels only; more than one mixes them
  # The campaigns split into train / val / test, in this order (stable splits). Any other campaign is held out:
  # scored by the `holdout` stage, not trained on. `haarn campaign train <id>` appends one; null: every campaign.
  train_campaigns: [chamber_env, chamber_thermal, flight_2000m, flight_3000m, flight_4000m, flight_4500m,
                    flight_clockfault, flight_0000m, flight_1000m, flight_5500m]
train:                         # HAARN training (pipeline/learn/train.py): hybrid loss L = L_ETE + lambda_H * L_Heat
  lambda_heat: 10.0            # lambda_H; L_Heat in normalised current units (I - I_min)/(I_max - I_min)
  learning_rate: 0.001         # Adam
  weight_decay: 0.0
  batch_size: 512              # two variants are trained (haarn, haarn_paper): kept cheap for the default repro
  epochs: 30                   # upper bound; early stopping on the validation loss
  early_stopping_patience: 6
  early_stopping_min_delta: 1.0e-6
  num_threads: 1               # fixed for bit-reproducible weights on CPU
  current_limit_min_a: 10.0    # I_min of the I_limit sigmoid band
  current_limit_max_a: 80.0    # I_max
  register_alias: champion     # MLflow registered model "haarn" alias
  # Thrust consistency of haarn's (omega, delta) on the calibrated rotor (issue 11 item 2; docs/model.md): lambda_T of
  # L_Thrust = mean((dT/T_ref)^2) and, for the same variants, epochs with the dropout off after the main phase (the
  # dropout-before-BN3 variance shift moved the eval-mode thrust by -3 %). haarn_paper keeps the paper's loss.
  lambda_thrust: 10.0
  thrust_variants: [haarn]
  thrust_ref_floor_n: 10.0     # T_ref = max(T_label, this) [N]
  dropout_off_epochs: 30       # upper bound; the same early stopping
  dropout_off_lr_frac: 0.3     # Adam at learning_rate * this in that phase
  # Label-function augmentation of haarn's training split (pipeline/learn/augment.py; docs/model.md "Augmented
  # copies", 2026-12-24): 3 copies of the logged rows with RH and the motor's temperature rise permuted across rows
  # and the thrust scaled by U(0.85, 1.15), each relabelled by the same search on the calibrated plant. Without it
  # the network learned the campaigns' humidity and motor temperature (dω/dRH 2.8 rpm/% against the labels' 0.05).
  augment: {copies: 3, permute: [rh_pct, motor_temp_rise_k], thrust_scale: [0.85, 1.15], variants: [haarn]}
quantize:                      # INT8 PTQ + integer reference + C (pipeline/deploy/quantize.py)
  engine: qnnpack              # torch quantized engine (full 8-bit activations, no int16 saturation)
  calibration_rows: 0          # 0: calibrate on the whole training split
  check_c: true                # compile the generated C with the host gcc and compare bit for bit
  # ptq: post-training static; qat: the same observers and convert after fake-quant fine-tuning from the FP32
  # weights on a distillation loss to the FP32 outputs (quantize.qat; docs/evaluation.md "Speed from the network: QAT")
  method: ptq
  qat: {epochs: 10, learning_rate: 1.0e-5, batch_size: 256}
evaluate:                 # closed-loop scenarios (pipeline/evaluation/schedule.py DEFAULTS holds every key)
  seeds: 5
  static_current_limit_a: 80.0
  dt_plant_s: 0.01
  workers: 2
  batched: true          # each scenario's controllers x seeds as one batch of vehicles (bit-identical)
  # The 50 ms inference deadline is the flight controller's (make mcu measures 0.11-0.37 ms per inference on a
  # Cortex-M7); host Python time on a loaded machine is not that latency and made the results depend on load.
  # The deadline path is tested with an injected clock (tests/test_control_haarn.py).
  guard: {deadline_ms: .inf}
  # rotor_map: the calibrated rotor's speed for the demand at the network's collective (a physics-guided head);
  # network: the network's own speed (issue 11 item 2). With train.lambda_thrust and dropout_off_epochs, network met
  # every Done-when figure in one training run and missed the climb limit (0.059-0.060 m/s at 3000/4000 m) on the
  # next, whose weights differ only by the calibrated plant's 9th digit (docs/evaluation.md, "Speed from the network",
  # 2026-12-24). Second session: that miss was the 1-s bursts after the thermal leaps (the climb is now measured over
  # the continuous hold, evaluate.sweep); with it, network on main's model meets every figure, but retrains at
  # train.seed 390/391 tripped Table 3 (5/5; rotor_map too) before the thermal rule below (0/5 with both since).
  # Fifth session (docs/evaluation.md, "Speed from the network: QAT"): with the current code network's FP32 model
  # misses the sweep's 99.5 % at train.seed 389/390/391 (99.10-99.42 %); quantize.method: qat brings INT8 - FP32 to
  # 0.05-0.09 % but cannot close an FP32 gap. Sixth session: that gap was the campaigns' confounded humidity and
  # motor temperature; trained on train.augment's relabelled copies the network's own speed is the default.
  haarn_omega_source: network
  # haarn's thermal protection by the operating point (pipeline/control/thermal.py; every key: ThermalSteerConfig):
  # from margin_c below table3.threshold_c on the PT1000 reading (released release_k further below) the collective is
  # the calibrated plant's least-motor-loss one for the demand in the sensed air (speed from the rotor map). Without
  # it, Table 3's 0 trips held for main's model only; retrains at train.seed 390/391 tripped 5/5 (docs/evaluation.md,
  # "Thermal protection by the operating point", 2026-12-24). trigger: off = the network's collective always.
  haarn_thermal: {trigger: temperature, margin_c: 10.0, release_k: 5.0}
  # The envelope (pipeline/closedloop/envelope.py): static and closed loop (thrust capacity at the saturated
  # altitude-hold demand on a shared grid, one pool of batches); every key: EnvelopeConfig there.
  envelope: {closed_loop: true}
  table3: {duration_s: 1800.0}
  sweep: {duration_s: 600.0}

tracking:                      # pipeline/tracking.py: who moves the `champion` alias of the registered models
  champion_rule: beats_champion  # beats_champion | never | always; `dvc exp run` never moves it (`haarn promote RUN` does)
  champion_metric: test.omega_rmse_rpm   # MLflow metric of the train run, lower is better
