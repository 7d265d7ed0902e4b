# The pipeline. Per-campaign stages are `foreach` over `campaigns` in params.yaml, so adding or changing
# one campaign reruns only its own stages and the combining ones.
stages:
  plant_report:
    cmd: python -m pipeline.stages.plant_report
    deps: [pipeline/stages/plant_report.py, pipeline/__init__.py, pipeline/atomicio.py, pipeline/config.py,
          pipeline/numerics.py, pipeline/paper.py, pipeline/paper_figures.yaml, pipeline/physics/__init__.py,
          pipeline/physics/_step_kernel.py, pipeline/physics/atmosphere.py, pipeline/physics/battery.py,
          pipeline/physics/esc.py, pipeline/physics/motor.py, pipeline/physics/params.py,
          pipeline/physics/plant.py, pipeline/physics/rotor.py, pipeline/physics/thermal.py,
          pipeline/physics/vehicle.py, pipeline/reports/__init__.py, pipeline/reports/plant.py,
          pipeline/stages/__init__.py]
    outs:
      - reports/plant.md: {cache: false}
      - reports/figures/plant: {cache: false}
      - reports/metrics/plant_report.json: {cache: false}

  simulate:
    cmd: python -m pipeline.stages.simulate
    # The simulated vehicle's file (simulation.vehicle): the true plant is one production unit drawn from it.
    deps: [pipeline/stages/simulate.py, pipeline/__init__.py, pipeline/atomicio.py, pipeline/config.py,
          pipeline/ledger.py, pipeline/numerics.py, pipeline/physics/__init__.py, pipeline/physics/_step_kernel.py,
          pipeline/physics/atmosphere.py, pipeline/physics/battery.py, pipeline/physics/esc.py,
          pipeline/physics/motor.py, pipeline/physics/params.py, pipeline/physics/plant.py,
          pipeline/physics/rotor.py, pipeline/physics/thermal.py, pipeline/physics/vehicle.py,
          pipeline/prep/__init__.py, pipeline/prep/filters.py, pipeline/prep/timebase.py, pipeline/procutil.py,
          pipeline/progress.py, pipeline/sim, pipeline/stages/__init__.py, pipeline/stages/_entry.py,
          pipeline/truth.py, pipeline/vehicles.py, 'vehicles/${simulation.vehicle}.yaml']
    # Only the simulated vehicle's entry: registering another vehicle does not rerun the simulator.
    params: [seed, simulation, 'vehicles.${simulation.vehicle}']
    outs:
      - data/raw/sim
      - data/truth
      - reports/metrics/simulate.json: {cache: false}

  # The code of the per-campaign stages, once: each code_<stage> lists the modules pipeline.stages.<stage> runs and
  # writes their fingerprint; every <stage>@<campaign> depends on that one file instead of the modules. A module
  # change still reruns every campaign (through the fingerprint), and dvc.lock holds each module once, not once per
  # campaign: DVC rewrites the whole lock after every stage (docs/scaling.md, "DVC's own cost per stage").
  code_ingest:
    cmd: python -m pipeline.stages.code_fingerprint --stage ingest
    deps: [pipeline/stages/code_fingerprint.py, pipeline/__init__.py, pipeline/atomicio.py, pipeline/codedeps.py,
          pipeline/config.py, pipeline/io/__init__.py, pipeline/io/canonical.py, pipeline/io/dataflash.py,
          pipeline/io/manifest.py, pipeline/io/mcap_reader.py, pipeline/io/propose.py, pipeline/io/ros2_bag.py,
          pipeline/io/ros2_types.py, pipeline/io/stand_csv.py, pipeline/io/ulog.py, pipeline/io/units.py,
          pipeline/io/vocabulary.py, pipeline/ledger.py, pipeline/numerics.py, pipeline/physics/__init__.py,
          pipeline/physics/atmosphere.py, pipeline/physics/params.py, pipeline/prep/__init__.py,
          pipeline/prep/ingest.py, pipeline/stages/__init__.py, pipeline/stages/_entry.py,
          pipeline/stages/ingest.py, schemas/__init__.py, schemas/report.py, schemas/streams.py]
    outs:
      - data/code/ingest.json

  code_prepare:
    cmd: python -m pipeline.stages.code_fingerprint --stage prepare
    deps: [pipeline/stages/code_fingerprint.py, pipeline/__init__.py, pipeline/atomicio.py, pipeline/codedeps.py,
          pipeline/config.py, pipeline/ledger.py, pipeline/numerics.py, pipeline/prep/__init__.py,
          pipeline/prep/align.py, pipeline/prep/filters.py, pipeline/prep/prepare.py, pipeline/prep/resample.py,
          pipeline/prep/timebase.py, pipeline/stages/__init__.py, pipeline/stages/_entry.py,
          pipeline/stages/prepare.py, schemas/__init__.py, schemas/frames.py, schemas/report.py,
          schemas/streams.py]
    outs:
      - data/code/prepare.json

  code_fuse:
    cmd: python -m pipeline.stages.code_fingerprint --stage fuse
    deps: [pipeline/stages/code_fingerprint.py, pipeline/__init__.py, pipeline/atomicio.py, pipeline/codedeps.py,
          pipeline/config.py, pipeline/ledger.py, pipeline/numerics.py, pipeline/paper.py,
          pipeline/paper_figures.yaml, pipeline/physics/__init__.py, pipeline/physics/atmosphere.py,
          pipeline/physics/params.py, pipeline/prep/__init__.py, pipeline/prep/filters.py, pipeline/prep/fuse.py,
          pipeline/prep/fusion.py, pipeline/prep/timebase.py, pipeline/reports/__init__.py,
          pipeline/reports/quality.py, pipeline/stages/__init__.py, pipeline/stages/_entry.py,
          pipeline/stages/fuse.py, pipeline/truth.py, schemas/__init__.py, schemas/frames.py, schemas/report.py,
          schemas/streams.py]
    outs:
      - data/code/fuse.json

  code_calibration_input:
    cmd: python -m pipeline.stages.code_fingerprint --stage calibration_input
    deps: [pipeline/stages/code_fingerprint.py, pipeline/__init__.py, pipeline/atomicio.py,
          pipeline/calibration/__init__.py, pipeline/calibration/inputs.py, pipeline/codedeps.py,
          pipeline/config.py, pipeline/numerics.py, pipeline/stages/__init__.py, pipeline/stages/_entry.py,
          pipeline/stages/calibration_input.py]
    outs:
      - data/code/calibration_input.json

  code_label:
    cmd: python -m pipeline.stages.code_fingerprint --stage label
    deps: [pipeline/stages/code_fingerprint.py, pipeline/__init__.py, pipeline/atomicio.py, pipeline/codedeps.py,
          pipeline/config.py, pipeline/io/__init__.py, pipeline/io/canonical.py, pipeline/io/dataflash.py,
          pipeline/io/manifest.py, pipeline/io/mcap_reader.py, pipeline/io/propose.py, pipeline/io/ros2_bag.py,
          pipeline/io/ros2_types.py, pipeline/io/stand_csv.py, pipeline/io/ulog.py, pipeline/io/units.py,
          pipeline/io/vocabulary.py, pipeline/labels, pipeline/ledger.py, pipeline/numerics.py,
          pipeline/physics/__init__.py, pipeline/physics/_step_kernel.py, pipeline/physics/atmosphere.py,
          pipeline/physics/battery.py, pipeline/physics/esc.py, pipeline/physics/motor.py,
          pipeline/physics/params.py, pipeline/physics/plant.py, pipeline/physics/rotor.py,
          pipeline/physics/thermal.py, pipeline/physics/vehicle.py, pipeline/prep/__init__.py,
          pipeline/prep/timebase.py, pipeline/progress.py, pipeline/stages/__init__.py, pipeline/stages/_entry.py,
          pipeline/stages/label.py, pipeline/vehicles.py, schemas/__init__.py, schemas/report.py,
          schemas/streams.py]
    outs:
      - data/code/label.json

  # One stage per campaign: a campaign whose files cannot be read fails alone; the others go on.
  ingest:
    foreach: ${campaigns}
    do:
      cmd: python -m pipeline.stages.ingest --campaign ${key}
      deps:
        - data/code/ingest.json
        - ${item.raw}
      params:
        - campaigns.${key}
      outs:
        - data/interim/${key}/streams
        - data/interim/${key}/ingest

  # The split files, not the dataset folder (its ledger.json changes with every campaign's counts): train reads
  # all three (val: early stopping, test: its metrics), quantize too (load_splits); docs/scaling.md says what reruns.
  train:
    cmd: python -m pipeline.stages.train
    deps: [pipeline/stages/train.py, pipeline/__init__.py, pipeline/atomicio.py, pipeline/config.py,
          pipeline/deploy/__init__.py, pipeline/deploy/int8_pyfunc.py, pipeline/deploy/int8_reference.py,
          pipeline/labels/__init__.py, pipeline/labels/grid.py, pipeline/labels/problem.py,
          pipeline/labels/refine.py, pipeline/labels/search.py, pipeline/labels/table.py,
          pipeline/labels/thermal.py, pipeline/labels/thermal_limit.py, pipeline/learn/__init__.py,
          pipeline/learn/augment.py, pipeline/learn/model.py, pipeline/learn/thrust.py, pipeline/learn/train.py,
          pipeline/numerics.py, pipeline/physics/__init__.py, pipeline/physics/_step_kernel.py,
          pipeline/physics/atmosphere.py, pipeline/physics/battery.py, pipeline/physics/esc.py,
          pipeline/physics/motor.py, pipeline/physics/params.py, pipeline/physics/plant.py,
          pipeline/physics/rotor.py, pipeline/physics/thermal.py, pipeline/physics/vehicle.py,
          pipeline/progress.py, pipeline/reports/__init__.py, pipeline/reports/plotting.py,
          pipeline/stages/__init__.py, pipeline/stages/_entry.py, pipeline/tracking.py, pipeline/vehicles.py,
          data/processed/dataset/train.parquet, data/processed/dataset/val.parquet,
          data/processed/dataset/test.parquet, models/vehicles, data/label_tables]
    params: [seed, train, tracking, dataset.vehicles, labels]
    outs:
      - models/haarn_fp32.pt
      - models/haarn_paper_fp32.pt
      - models/haarn_run.json: {cache: false}
      - reports/metrics/train.json: {cache: false}
    plots:
      - reports/figures/train: {cache: false}

  quantize:
    cmd: python -m pipeline.stages.quantize
    # reports/metrics/mcu.json: written by `make mcu` (not a stage: it needs the ARM toolchain and QEMU), committed
    # to git; the report uses it when its artifact sha256 matches the C this stage writes (the C is byte-stable).
    deps: [pipeline/stages/quantize.py, pipeline/__init__.py, pipeline/atomicio.py, pipeline/config.py,
          pipeline/deploy, pipeline/labels/__init__.py, pipeline/labels/grid.py, pipeline/labels/problem.py,
          pipeline/labels/refine.py, pipeline/labels/search.py, pipeline/labels/table.py,
          pipeline/labels/thermal.py, pipeline/labels/thermal_limit.py, pipeline/learn/__init__.py,
          pipeline/learn/augment.py, pipeline/learn/model.py, pipeline/learn/thrust.py, pipeline/learn/train.py,
          pipeline/numerics.py, pipeline/paper.py, pipeline/paper_figures.yaml, pipeline/physics/__init__.py,
          pipeline/physics/_step_kernel.py, pipeline/physics/atmosphere.py, pipeline/physics/battery.py,
          pipeline/physics/esc.py, pipeline/physics/motor.py, pipeline/physics/params.py,
          pipeline/physics/plant.py, pipeline/physics/rotor.py, pipeline/physics/thermal.py,
          pipeline/physics/vehicle.py, pipeline/progress.py, pipeline/reports/__init__.py,
          pipeline/reports/plotting.py, pipeline/stages/__init__.py, pipeline/stages/_entry.py,
          pipeline/tracking.py, pipeline/vehicles.py, models/haarn_fp32.pt, models/haarn_run.json,
          data/processed/dataset/train.parquet, data/processed/dataset/val.parquet,
          data/processed/dataset/test.parquet, reports/metrics/mcu.json]
    params: [seed, quantize]
    outs:
      - models/haarn_int8
      - reports/quantization.md: {cache: false}
      - reports/metrics/quantize.json: {cache: false}

  # The deployed models scored on the held-out campaigns (params.yaml dataset.train_campaigns): a campaign that is
  # added but not trained on reruns this stage, not train / quantize / evaluate (docs/scaling.md).
  holdout:
    cmd: python -m pipeline.stages.holdout
    deps: [pipeline/stages/holdout.py, pipeline/__init__.py, pipeline/atomicio.py, pipeline/config.py,
          pipeline/deploy/__init__.py, pipeline/deploy/int8_pyfunc.py, pipeline/deploy/int8_reference.py,
          pipeline/labels/__init__.py, pipeline/labels/bus.py, pipeline/learn/__init__.py,
          pipeline/learn/dataset.py, pipeline/learn/holdout.py, pipeline/learn/model.py, pipeline/ledger.py,
          pipeline/numerics.py, pipeline/physics/__init__.py, pipeline/physics/atmosphere.py,
          pipeline/physics/params.py, pipeline/reports/__init__.py, pipeline/reports/plotting.py,
          pipeline/stages/__init__.py, pipeline/stages/_entry.py, pipeline/tracking.py, pipeline/vehicles.py,
          data/processed/dataset/holdout.parquet, models/haarn_fp32.pt, models/haarn_paper_fp32.pt,
          models/haarn_int8, models/haarn_run.json, reports/metrics/train.json]
    outs:
      - reports/metrics/holdout.json: {cache: false}

  prepare:
    foreach: ${campaigns}
    do:
      cmd: python -m pipeline.stages.prepare --campaign ${key}
      deps:
        - data/code/prepare.json
        - data/interim/${key}/streams
      params:
        - campaigns.${key}
        - align
        - filters
      outs:
        - data/interim/${key}/aligned.parquet
        - data/interim/${key}/prepare

  # The report reads data/truth/<id> when it exists (simulated campaigns); it is not a declared dependency:
  # real campaigns have none, and truth only changes with the raw data, which reruns this stage anyway.
  fuse:
    foreach: ${campaigns}
    do:
      cmd: python -m pipeline.stages.fuse --campaign ${key}
      deps:
        - data/code/fuse.json
        - data/interim/${key}/aligned.parquet
        - data/interim/${key}/prepare      # incl. aligned_stamps.parquet: the report never re-aligns
        - data/interim/${key}/ingest
      params:
        - campaigns.${key}
        - fusion
        - filters
      outs:
        - data/interim/${key}/fused.parquet
        - data/interim/${key}/fuse
        - reports/quality/${key}.md:
            cache: false
        - reports/quality/${key}:
            cache: false

  fusion_summary:
    cmd: python -m pipeline.stages.fusion_summary
    deps:
      - pipeline/stages/fusion_summary.py
      - pipeline/__init__.py
      - pipeline/atomicio.py
      - pipeline/config.py
      - pipeline/numerics.py
      - pipeline/reports/__init__.py
      - pipeline/reports/fusion_summary.py
      - pipeline/stages/__init__.py
      - pipeline/stages/_entry.py
      - data/interim
    params:
      - campaigns
    outs:
      - reports/metrics/fusion.json:
          cache: false

  # The model-independent half of the evaluation (issue 15): PID, lookup, autopilot and the oracle over the same
  # schedule and envelope, no models/ dependency, so a retrained model does not refly them. `evaluate` reads their
  # runs from data/evaluation/baselines.pkl (pipeline/evaluation/baselines.py) and flies only the HAARN controllers.
  # Its params: the keys of params.yaml's `evaluate` one by one, without the HAARN-only ones (baselines.HAARN_ONLY_KEYS)
  # and the scheduling ones (workers, batched: bit-identical results, tested;
  # tests/test_baselines_fingerprint.py keeps this list equal to params.yaml's keys minus those). DVC refuses a key
  # params.yaml lacks, so a key that is only a default (table1, faults, ...) is added here when params.yaml gets it.
  evaluate_baselines:
    cmd: python -m pipeline.stages.evaluate_baselines
    deps: [pipeline/stages/evaluate_baselines.py, pipeline/__init__.py, pipeline/atomicio.py, pipeline/closedloop,
          pipeline/config.py, pipeline/control, pipeline/deploy/__init__.py, pipeline/deploy/int8_reference.py,
          pipeline/evaluation/__init__.py, pipeline/evaluation/baselines.py, pipeline/evaluation/controllers.py,
          pipeline/evaluation/envelope.py, pipeline/evaluation/runner.py, pipeline/evaluation/schedule.py,
          pipeline/learn/__init__.py, pipeline/learn/model.py, pipeline/numerics.py, pipeline/physics,
          pipeline/prep/__init__.py, pipeline/prep/fusion.py, pipeline/prep/timebase.py, pipeline/procutil.py,
          pipeline/progress.py, pipeline/sim/__init__.py, pipeline/sim/campaigns.py, pipeline/sim/clocks.py,
          pipeline/sim/sensors.py, pipeline/sim/true_plant.py, pipeline/stages/__init__.py,
          pipeline/stages/_entry.py, pipeline/vehicles.py, 'models/vehicles/${simulation.vehicle}.json',
          'vehicles/${simulation.vehicle}.yaml']
    params: [evaluate.seeds, evaluate.static_current_limit_a, evaluate.dt_plant_s,
             evaluate.envelope, evaluate.table3, evaluate.sweep, seed, fusion, simulation.vehicle,
             'vehicles.${simulation.vehicle}']
    outs:
      - data/evaluation/baselines.pkl

  evaluate:
    cmd: python -m pipeline.stages.evaluate
    deps: [pipeline/stages/evaluate.py, pipeline/__init__.py, pipeline/atomicio.py, pipeline/closedloop,
          pipeline/config.py, pipeline/control, pipeline/deploy/__init__.py, pipeline/deploy/int8_pyfunc.py,
          pipeline/deploy/int8_reference.py, pipeline/evaluation, pipeline/learn/__init__.py,
          pipeline/learn/model.py, pipeline/numerics.py, pipeline/paper.py, pipeline/paper_figures.yaml,
          pipeline/physics, pipeline/prep/__init__.py, pipeline/prep/fusion.py, pipeline/prep/timebase.py,
          pipeline/procutil.py, pipeline/progress.py, pipeline/reports/__init__.py, pipeline/reports/plotting.py,
          pipeline/sim/__init__.py, pipeline/sim/campaigns.py, pipeline/sim/clocks.py, pipeline/sim/sensors.py,
          pipeline/sim/true_plant.py, pipeline/stages/__init__.py, pipeline/stages/_entry.py, pipeline/tracking.py,
          pipeline/vehicles.py, models/haarn_fp32.pt, models/haarn_paper_fp32.pt, models/haarn_int8,
          'models/vehicles/${simulation.vehicle}.json', data/evaluation/baselines.pkl,
          'vehicles/${simulation.vehicle}.yaml']
    params: [evaluate, seed, fusion, simulation.vehicle, 'vehicles.${simulation.vehicle}']
    outs:
      - reports/evaluation.md: {cache: false}
      - reports/figures/evaluation: {cache: false}
      - reports/evaluation: {cache: false}
      - reports/metrics/evaluate.json: {cache: false}

  # What the fits read, one folder per campaign kind (issue 15; pipeline/calibration/inputs.py): a chamber
  # campaign's aligned frame and campaign.json (id, kind, params entry) under data/calibration_input/chamber/<id>, a
  # flight campaign's campaign.json alone under data/calibration_input/flight/<id>. DVC cannot filter `campaigns` by
  # kind in a foreach, so every campaign has the stage; only a chamber campaign's lands where calibrate@ looks.
  calibration_input:
    foreach: ${campaigns}
    do:
      cmd: python -m pipeline.stages.calibration_input --campaign ${key}
      deps:
        - data/code/calibration_input.json
        - data/interim/${key}/aligned.parquet
      params:
        - campaigns.${key}
      outs:
        - data/calibration_input/${item.kind}/${key}

  # Calibration per vehicle (issues #4, #12): calibrate@<vehicle> fits the vehicle's identifiable parameters from
  # the chamber campaigns that name it (campaigns.<id>.vehicle; a torque-less stand: thrust and bus power only), or
  # writes its datasheet values with `calibrated: false` when none does. It depends on the chamber campaigns'
  # folder data/calibration_input/chamber (their frames and vehicles), not on data/interim nor on `campaigns`: a
  # flight campaign does not rerun it; a chamber campaign of any vehicle does (DVC cannot filter by vehicle), and
  # the JSON is byte-stable, so an unchanged fit does not rerun the labels.
  calibrate:
    foreach: ${vehicles}
    do:
      cmd: python -m pipeline.stages.calibrate --vehicle ${key}
      deps:
        - pipeline/stages/calibrate.py
        - pipeline/__init__.py
        - pipeline/atomicio.py
        - pipeline/calibration
        - pipeline/config.py
        - pipeline/deploy/__init__.py
        - pipeline/deploy/int8_pyfunc.py
        - pipeline/deploy/int8_reference.py
        - pipeline/learn/__init__.py
        - pipeline/learn/model.py
        - pipeline/numerics.py
        - pipeline/physics/__init__.py
        - pipeline/physics/_step_kernel.py
        - pipeline/physics/atmosphere.py
        - pipeline/physics/battery.py
        - pipeline/physics/esc.py
        - pipeline/physics/motor.py
        - pipeline/physics/params.py
        - pipeline/physics/plant.py
        - pipeline/physics/rotor.py
        - pipeline/physics/thermal.py
        - pipeline/physics/vehicle.py
        - pipeline/reports/__init__.py
        - pipeline/reports/plotting.py
        - pipeline/stages/__init__.py
        - pipeline/stages/_entry.py
        - pipeline/tracking.py
        - pipeline/vehicles.py
        - ${item.file}
        - data/calibration_input/chamber
      params:
        - seed
        - calibrate
        - vehicles.${key}
      outs:
        - models/vehicles/${key}.json:
            cache: false
        - reports/metrics/calibrate/${key}.json:
            cache: false

  # Every vehicle's fit against its datasheet and, for the simulated vehicle, the simulator's true unit; and the
  # label error the remaining model mismatch causes (labels on the calibrated plant vs the true plant's optimum,
  # on a sample of the simulated campaigns' labels). The only calibration module that reads truth.
  calibration_report:
    cmd: python -m pipeline.stages.calibration_report
    deps: [pipeline/stages/calibration_report.py, pipeline/__init__.py, pipeline/atomicio.py, pipeline/calibration,
          pipeline/config.py, pipeline/deploy/__init__.py, pipeline/deploy/int8_pyfunc.py,
          pipeline/deploy/int8_reference.py, pipeline/labels/__init__.py, pipeline/labels/grid.py,
          pipeline/labels/problem.py, pipeline/labels/refine.py, pipeline/labels/search.py,
          pipeline/labels/table.py, pipeline/labels/thermal.py, pipeline/labels/thermal_limit.py,
          pipeline/learn/__init__.py, pipeline/learn/model.py, pipeline/numerics.py, pipeline/physics/__init__.py,
          pipeline/physics/_step_kernel.py, pipeline/physics/atmosphere.py, pipeline/physics/battery.py,
          pipeline/physics/esc.py, pipeline/physics/motor.py, pipeline/physics/params.py,
          pipeline/physics/plant.py, pipeline/physics/rotor.py, pipeline/physics/thermal.py,
          pipeline/physics/vehicle.py, pipeline/progress.py, pipeline/reports/__init__.py,
          pipeline/reports/calibration.py, pipeline/reports/plotting.py, pipeline/sim/__init__.py,
          pipeline/sim/sensors.py, pipeline/sim/true_plant.py, pipeline/stages/__init__.py, pipeline/tracking.py,
          pipeline/truth.py, pipeline/vehicles.py, models/vehicles, data/truth, data/labeled,
          data/calibration_input/chamber, data/label_tables]
    params: [campaigns, vehicles, labels, simulation.sensors, simulation.vehicle]
    outs:
      - reports/calibration.md: {cache: false}
      - reports/figures/calibration: {cache: false}
      - reports/metrics/calibration.json: {cache: false}

  # The rotor table of the label search, once per vehicle (issue 15): it depends on the vehicle's calibrated rotor
  # and the labels' table settings only, not on a campaign's data, so every label@<campaign> of the vehicle reads
  # it instead of rebuilding it. A foreach over `vehicles` like calibrate@: a vehicle registered by
  # `haarn vehicle new` gets its own. Not under data/interim (the per-campaign folders).
  label_table:
    foreach: ${vehicles}
    do:
      cmd: python -m pipeline.stages.label_table --vehicle ${key}
      deps:
        - pipeline/stages/label_table.py
        - pipeline/__init__.py
        - pipeline/atomicio.py
        - pipeline/config.py
        - pipeline/io/__init__.py
        - pipeline/io/canonical.py
        - pipeline/io/dataflash.py
        - pipeline/io/manifest.py
        - pipeline/io/mcap_reader.py
        - pipeline/io/propose.py
        - pipeline/io/ros2_bag.py
        - pipeline/io/ros2_types.py
        - pipeline/io/stand_csv.py
        - pipeline/io/ulog.py
        - pipeline/io/units.py
        - pipeline/io/vocabulary.py
        - pipeline/labels
        - pipeline/ledger.py
        - pipeline/numerics.py
        - pipeline/physics/__init__.py
        - pipeline/physics/_step_kernel.py
        - pipeline/physics/atmosphere.py
        - pipeline/physics/battery.py
        - pipeline/physics/esc.py
        - pipeline/physics/motor.py
        - pipeline/physics/params.py
        - pipeline/physics/plant.py
        - pipeline/physics/rotor.py
        - pipeline/physics/thermal.py
        - pipeline/physics/vehicle.py
        - pipeline/prep/__init__.py
        - pipeline/prep/timebase.py
        - pipeline/progress.py
        - pipeline/stages/__init__.py
        - pipeline/stages/_entry.py
        - pipeline/vehicles.py
        - schemas/__init__.py
        - schemas/report.py
        - schemas/streams.py
        - models/vehicles/${key}.json
      params:
        - labels
      outs:
        - data/label_tables/${key}.npz

  # One label stage per campaign: a new campaign labels only itself. Outputs live in data/labeled/<id>/ (not
  # data/processed/) so that the dataset stage can depend on the whole folder without overlapping its own out.
  label:
    foreach: ${campaigns}
    do:
      cmd: python -m pipeline.stages.label --campaign ${key}
      deps:
        - data/code/label.json
        - models/vehicles/${item.vehicle}.json
        - data/label_tables/${item.vehicle}.npz
        - data/interim/${key}/fused.parquet
        - data/interim/${key}/prepare/alignment_verdict.json
        - ${item.raw}/campaign.yaml
      params:
        - campaigns.${key}
        - labels
        - align.label_if_failed
        - align.rate_hz
      outs:
        - data/labeled/${key}

  dataset:
    cmd: python -m pipeline.stages.dataset
    deps: [pipeline/stages/dataset.py, pipeline/__init__.py, pipeline/atomicio.py, pipeline/config.py,
          pipeline/labels/__init__.py, pipeline/labels/bus.py, pipeline/learn/__init__.py,
          pipeline/learn/dataset.py, pipeline/ledger.py, pipeline/numerics.py, pipeline/physics/__init__.py,
          pipeline/physics/atmosphere.py, pipeline/physics/params.py, pipeline/stages/__init__.py,
          pipeline/stages/_entry.py, pipeline/vehicles.py, data/labeled]
    params: [seed, dataset, campaigns]
    outs:
      - data/processed/dataset
      - reports/dataset.md: {cache: false}
      - reports/metrics/labels.json: {cache: false}
      - reports/metrics/dataset.json: {cache: false}

  # The model's MLflow runs own their evaluation: logs the (possibly cached) evaluation onto the runs in
  # models/haarn_run.json — a retrained byte-identical model leaves `evaluate` skipped but is a new run.
  # Idempotent: a run `evaluate` already logged is left alone (pipeline/track.py).
  track:
    cmd: python -m pipeline.stages.track
    deps: [pipeline/stages/track.py, pipeline/__init__.py, pipeline/atomicio.py, pipeline/config.py,
          pipeline/deploy/__init__.py, pipeline/deploy/int8_pyfunc.py, pipeline/deploy/int8_reference.py,
          pipeline/learn/__init__.py, pipeline/learn/model.py, pipeline/numerics.py, pipeline/physics/__init__.py,
          pipeline/physics/atmosphere.py, pipeline/physics/params.py, pipeline/reports/__init__.py,
          pipeline/reports/plotting.py, pipeline/stages/__init__.py, pipeline/stages/_entry.py, pipeline/track.py,
          pipeline/tracking.py, models/haarn_run.json, models/haarn_int8, reports/metrics/evaluate.json,
          reports/evaluation, reports/figures/evaluation]

  # What `dvc metrics show/diff` and `dvc exp show` read: a few headline figures per stage (no timings:
  # those are in reports/benchmarks.json), and wide by-altitude tables for `dvc plots` (one column per
  # controller). The full reports/metrics/<stage>.json files keep every contract key (plain outputs).
  summary:
    cmd: python -m pipeline.stages.summary
    deps: [pipeline/stages/summary.py, pipeline/__init__.py, pipeline/atomicio.py, pipeline/config.py,
          pipeline/deploy/__init__.py, pipeline/deploy/int8_pyfunc.py, pipeline/deploy/int8_reference.py,
          pipeline/learn/__init__.py, pipeline/learn/model.py, pipeline/numerics.py, pipeline/physics/__init__.py,
          pipeline/physics/atmosphere.py, pipeline/physics/params.py, pipeline/reports/__init__.py,
          pipeline/reports/plotting.py, pipeline/reports/summary.py, pipeline/stages/__init__.py,
          pipeline/tracking.py, reports/metrics/simulate.json, reports/metrics/fusion.json,
          reports/metrics/calibration.json, reports/metrics/labels.json, reports/metrics/dataset.json,
          reports/metrics/train.json, reports/metrics/quantize.json, reports/metrics/evaluate.json,
          reports/evaluation]
    outs:
      - reports/plots: {cache: false}
    metrics:
      - reports/metrics/headline/simulate.json: {cache: false}
      - reports/metrics/headline/fusion.json: {cache: false}
      - reports/metrics/headline/calibration.json: {cache: false}
      - reports/metrics/headline/labels.json: {cache: false}
      - reports/metrics/headline/dataset.json: {cache: false}
      - reports/metrics/headline/train.json: {cache: false}
      - reports/metrics/headline/quantize.json: {cache: false}
      - reports/metrics/headline/evaluate.json: {cache: false}

  # docs/results.md: the results and the paper comparison rendered from the committed metrics (issue 16), so the
  # numbers in the docs cannot drift. cache: false: it is committed to git like the other docs.
  results_doc:
    cmd: python -m pipeline.stages.results_doc
    deps: [pipeline/stages/results_doc.py, pipeline/__init__.py, pipeline/atomicio.py, pipeline/config.py,
          pipeline/numerics.py, pipeline/paper.py, pipeline/paper_figures.yaml, pipeline/reports/__init__.py,
          pipeline/reports/results.py, pipeline/stages/__init__.py, reports/metrics/plant_report.json,
          reports/metrics/simulate.json, reports/metrics/fusion.json, reports/metrics/calibration.json,
          reports/metrics/labels.json, reports/metrics/dataset.json, reports/metrics/train.json,
          reports/metrics/quantize.json, reports/metrics/mcu.json, reports/metrics/evaluate.json,
          reports/benchmarks.json]
    outs:
      - docs/results.md: {cache: false}
      - reports/metrics/results_doc.json: {cache: false}

# `dvc plots show` / `dvc plots diff`: one line per controller (a column of the wide CSVs written by
# `summary`), titled, with axis labels and units. A new controller is a new column: add it to `y`.
plots:
  - ETE by altitude (hover, closed loop):
      template: linear
      x: alt_m
      y:
        reports/plots/by_altitude_ete.csv: &controllers [autopilot, haarn_fp32, haarn_int8, lookup, oracle, pid]
      title: Energy-to-thrust efficiency by altitude, one line per controller
      x_label: altitude (m)
      y_label: ETE (g/W)
  - Thrust loss by altitude:
      template: linear
      x: alt_m
      y:
        reports/plots/by_altitude_thrust_loss.csv: *controllers
      title: Thrust loss by altitude, one line per controller
      x_label: altitude (m)
      y_label: thrust loss (%)
  - Peak motor temperature by altitude:
      template: linear
      x: alt_m
      y:
        reports/plots/by_altitude_motor_temp.csv: *controllers
      title: Peak motor temperature by altitude, one line per controller
      x_label: altitude (m)
      y_label: peak motor temperature (°C)
  - Step response thrust (Table 2, 4000 m):
      template: linear
      x: t_s
      y:
        reports/plots/step_thrust.csv: *controllers
      title: Thrust during the 80 % step at 4000 m, one line per controller
      x_label: time (s)
      y_label: thrust (N)
  - Motor surface temperature (Table 3):
      template: linear
      x: t_s
      y:
        reports/plots/thermal_surface_temp.csv: *controllers
      title: Measured motor surface temperature, max-load hover at 4500 m, one line per controller
      x_label: time (s)
      y_label: PT1000 surface temperature (°C)
