"""Intervention controllers built on ruckig (pause, retract, hand-off) and the supervisor state
machine (the online-intervention issue). Speaks only an arm protocol of its own."""
