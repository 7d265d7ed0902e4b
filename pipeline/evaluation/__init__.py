"""The closed-loop evaluation of the paper's §5 (Tables 1–4, Fig. 4–6, the envelope, the fault cases).

Modules, named after the parts of the paper they compute (imports run downwards only, no circle):

* ``schedule``    — the ``evaluate`` section of params.yaml and which scenarios, controllers and seeds run
* ``controllers`` — the controllers under test and the learned models they load
* ``runner``      — the pool of runs (one batch of vehicles per scenario), the per-tick static bound
* ``envelope``    — the flight envelope (closed loop beside the static bound) and the MTOM gain
* ``metrics``     — Tables 1–4, the sweep by altitude, faults, guard, bound check from the run results
* ``diagnostics`` — the learned controllers' static loop gain at the Table 1 hover point
* ``report``      — reports/evaluation.md, its CSV tables and figures, MLflow logging
* ``baselines``   — stage evaluate_baselines: the model-independent controllers' runs, kept for ``run`` to reuse
* ``run``         — the stage's ``run_stage`` (called by ``pipeline/stages/evaluate.py``)
"""
