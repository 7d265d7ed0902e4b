"""Closed-loop evaluation helpers on top of the harness (``pipeline.closedloop.harness``): the per-tick static bound
(:mod:`.bound`) and the flight envelope (:mod:`.envelope`)."""
