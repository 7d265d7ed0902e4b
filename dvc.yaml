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
    deps: [pipeline/sim, pipeline/physics, pipeline/simulate.py]
    params: [seed, simulation]
    outs: [data/raw/sim, data/truth]
    metrics:
      - reports/metrics/simulate.json: {cache: false}
