# The unloaded motion, played ten times faster from 10 s on: a recording whose pace changes
# (for the adaptive tracker, `track --adaptive`).
name: speedup
description: Unloaded motion that speeds up tenfold at 10 s.
duration: 20.0
speedup: {at: 10.0, factor: 10.0}
joints:
  j1: [{type: sine, amplitude: 0.30, period: 14.0}]
  j2: [{type: sine, amplitude: 0.20, period: 11.0, phase_deg: 40}]
  j3: [{type: sine, amplitude: 0.25, period: 9.0, phase_deg: 100}]
tendons:
  "*/t1": [{type: sine, mean: 2.0, amplitude: 2.0, period: 7.0}]
  "*/t3": [{type: sine, mean: 2.0, amplitude: 2.0, period: 7.0, phase_deg: 180}]
  "*/t2": [{type: sine, mean: 1.5, amplitude: 1.5, period: 11.0, phase_deg: 60}]
  "*/t4": [{type: sine, mean: 1.5, amplitude: 1.5, period: 11.0, phase_deg: 240}]
tip_force: []
tip_moment: []
