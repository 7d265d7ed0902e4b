"""Plant calibration (the paper's §4.1.2, sensor calibration): a vehicle's chamber campaigns -> its fitted plant
(``fit``). The comparison with the simulator's truth is a report (:mod:`pipeline.reports.calibration`)."""
