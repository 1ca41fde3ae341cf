"""Intervention controllers built on ruckig (pause, retract, hand-off), the supervisor state
machine and its guard on every setpoint a controller commands. Speaks only an arm protocol of its
own."""
