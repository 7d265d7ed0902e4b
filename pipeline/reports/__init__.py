"""The writers: markdown reports, figures and metrics files (and the checks against truth the quality and
calibration reports show), docs/results.md from the committed metrics, and what ``haarn campaign`` prints.
Stages call them; they never import a stage."""
