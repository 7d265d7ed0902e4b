"""The embedded data source: a physics-based simulator writing raw campaigns exactly like real ones.

``clocks`` (sensor clocks, latency), ``sensors`` (error models), ``campaigns`` (scenario specs from
params.yaml), ``pilot`` (missions, altitude hold), ``chamber`` and ``flight`` (the two kinds of campaign),
``writers`` (MCAP, stand CSV), ``manifests`` (campaign.yaml), ``run`` (one campaign end to end). The
physics is imported from :mod:`pipeline.physics`, never re-implemented here.
"""
