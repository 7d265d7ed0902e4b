# The pipeline. Per-campaign stages are `foreach` over `campaigns` in params.yaml, so adding or changing
# one campaign reruns only its own stages and the combining ones.
stages:
  plant_report:
    cmd: python -m pipeline.plant_report
    deps: [pipeline/physics, pipeline/plant_report.py]
    outs:
      - reports/plant.md: {cache: false}
      - reports/figures/plant: {cache: false}

  simulate:
    cmd: python -m pipeline.simulate
    deps: [pipeline/sim, pipeline/physics, pipeline/simulate.py, pipeline/truth.py]
    params: [seed, simulation]
    outs: [data/raw/sim, data/truth]
    metrics:
      - reports/metrics/simulate.json: {cache: false}

  # One stage per campaign: a campaign whose files cannot be read fails alone; the others go on.
  ingest:
    foreach: ${campaigns}
    do:
      cmd: python -m pipeline.ingest --campaign ${key}
      deps:
        - pipeline/io
        - pipeline/ingest.py
        - schemas
        - ${item.raw}
      params:
        - campaigns.${key}
      outs:
        - data/interim/${key}/streams
        - data/interim/${key}/ingest

  train:
    cmd: python -m pipeline.train
    deps: [pipeline/model.py, pipeline/train.py, data/processed/dataset]
    params: [seed, train]
    outs:
      - models/haarn_fp32.pt
      - models/haarn_paper_fp32.pt
      - models/haarn_run.json: {cache: false}
    metrics:
      - reports/metrics/train.json: {cache: false}
    plots:
      - reports/figures/train: {cache: false}

  quantize:
    cmd: python -m pipeline.quantize
    deps: [pipeline/model.py, pipeline/quantize.py, pipeline/int8_reference.py, pipeline/codegen,
           models/haarn_fp32.pt, models/haarn_run.json, data/processed/dataset]
    params: [seed, quantize]
    outs:
      - models/haarn_int8
      - reports/quantization.md: {cache: false}
    metrics:
      - reports/metrics/quantize.json: {cache: false}

  prepare:
    foreach: ${campaigns}
    do:
      cmd: python -m pipeline.prepare --campaign ${key}
      deps:
        - pipeline/align.py
        - pipeline/resample.py
        - pipeline/filters.py
        - pipeline/prepare.py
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
      cmd: python -m pipeline.fuse --campaign ${key}
      deps:
        - pipeline/fusion.py
        - pipeline/fuse.py
        - pipeline/filters.py
        - pipeline/quality_report.py
        - data/interim/${key}/aligned.parquet
        - data/interim/${key}/prepare
        - data/interim/${key}/streams
      params:
        - campaigns.${key}
        - fusion
        - align
        - filters
      outs:
        - data/interim/${key}/fused.parquet
        - data/interim/${key}/fuse
        - reports/quality/${key}.md:
            cache: false
        - reports/quality/${key}:
            cache: false

  fusion_summary:
    cmd: python -m pipeline.fusion_summary
    deps:
      - pipeline/fusion_summary.py
      - data/interim
    params:
      - campaigns
    metrics:
      - reports/metrics/fusion.json:
          cache: false

  evaluate:
    cmd: python -m pipeline.evaluate
    deps: [pipeline/control, pipeline/closedloop, pipeline/evaluate.py, pipeline/eval_report.py, pipeline/scenarios.py,
           pipeline/physics, pipeline/sim, pipeline/fusion.py, pipeline/model.py, pipeline/int8_reference.py,
           models/haarn_fp32.pt, models/haarn_paper_fp32.pt, models/haarn_int8, models/plant_calibrated.json]
    params: [evaluate, seed, fusion]
    outs:
      - reports/evaluation.md: {cache: false}
      - reports/figures/evaluation: {cache: false}
    metrics:
      - reports/metrics/evaluate.json: {cache: false}
    plots:
      - reports/evaluation/fig6_by_altitude.csv: {x: alt_m, y: ete_g_per_w, cache: false}
      - reports/evaluation/fig5ab_step.csv: {x: t_s, y: thrust_n, cache: false}
      - reports/evaluation/fig5c_thermal.csv: {x: t_s, y: surface_meas_c, cache: false}

  # Calibration (issue #4). DVC cannot filter `campaigns` by kind, so the chamber campaigns are listed one by
  # one, in deps (their aligned frames) and params (their entries): adding a flight campaign does not rerun the
  # fit. A new chamber campaign is added to both lists (README: "Adding a flight campaign", chamber data).
  # The model JSON is byte-stable, so an unchanged fit does not rerun the labels.
  calibrate:
    cmd: python -m pipeline.calibrate
    deps:
      - pipeline/calibrate.py
      - pipeline/physics
      - data/interim/chamber_env/aligned.parquet
      - data/interim/chamber_thermal/aligned.parquet
    params: [seed, calibrate, campaigns.chamber_env, campaigns.chamber_thermal]
    outs:
      - models/plant_calibrated.json: {cache: false}    # small and reviewable: versioned in git

  calibration_report:
    cmd: python -m pipeline.calibration_report
    deps: [pipeline/calibration_report.py, pipeline/calibrate.py, pipeline/sim/sensors.py,
           models/plant_calibrated.json, data/truth]
    params: [campaigns.chamber_env, campaigns.chamber_thermal, simulation.sensors]
    outs:
      - reports/calibration.md: {cache: false}
    metrics:
      - reports/metrics/calibration.json: {cache: false}

  # One label stage per campaign: a new campaign labels only itself. Outputs live in data/labeled/<id>/ (not
  # data/processed/) so that the dataset stage can depend on the whole folder without overlapping its own out.
  label:
    foreach: ${campaigns}
    do:
      cmd: python -m pipeline.labels --campaign ${key}
      deps:
        - pipeline/labels.py
        - pipeline/thermal_limit.py
        - pipeline/physics
        - models/plant_calibrated.json
        - data/interim/${key}/fused.parquet
        - ${item.raw}/campaign.yaml
      params:
        - campaigns.${key}
        - labels
      outs:
        - data/labeled/${key}

  dataset:
    cmd: python -m pipeline.dataset
    deps: [pipeline/dataset.py, data/labeled]
    params: [seed, dataset, campaigns]
    outs:
      - data/processed/dataset
      - reports/dataset.md: {cache: false}
    metrics:
      - reports/metrics/labels.json: {cache: false}
      - reports/metrics/dataset.json: {cache: false}
