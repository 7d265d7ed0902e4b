# Parameters of every stage. Each top-level section belongs to one stage (see docs/CONTRACTS.md).
seed: 389

# The embedded default: a physics-based simulator writes raw campaigns under data/raw/sim/.
simulation:
  scale: 1.0            # multiplies every campaign's duration (10 -> ten times the data)
  campaigns: {}         # filled by the simulator section below

# Every campaign the pipeline ingests, keyed by id. `haarn campaign add` appends real ones here.
campaigns: {}

align: {}
filters: {}
fusion: {}
calibrate: {}
labels: {}
dataset: {}
train: {}
quantize: {}
evaluate: {}
