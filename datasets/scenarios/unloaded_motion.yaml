# Unloaded motion: the base joints sweep and antagonistic tendon pairs bend both segments
# through about +-40 deg in two planes; no external load.
name: unloaded_motion
description: Joints sweep, tendons bend both segments in two planes, no external load.
duration: 20.0
joints:
  j1: [{type: sine, amplitude: 0.30, period: 14.0}]
  j2: [{type: sine, amplitude: 0.20, period: 11.0, phase_deg: 40}]
  j3: [{type: sine, amplitude: 0.25, period: 9.0, phase_deg: 100}]
tendons:                       # N; t1/t3 and t2/t4 are antagonistic pairs (phases 45/225, 135/315 deg)
  "*/t1": [{type: sine, mean: 2.0, amplitude: 2.0, period: 7.0}]
  "*/t3": [{type: sine, mean: 2.0, amplitude: 2.0, period: 7.0, phase_deg: 180}]
  "*/t2": [{type: sine, mean: 1.5, amplitude: 1.5, period: 11.0, phase_deg: 60}]
  "*/t4": [{type: sine, mean: 1.5, amplitude: 1.5, period: 11.0, phase_deg: 240}]
tip_force: []
tip_moment: []
