# A tip load that comes and goes: the unloaded motion plus a 0.15 N sideways tip force
# (base frame) from 6 s to 14 s with 1.5 s ramps: the load bends the robot the modal model
# knows nothing about.
name: tip_load
description: Unloaded motion plus a 0.15 N tip force from 6 s to 14 s (1.5 s ramps).
duration: 20.0
joints:
  j1: [{type: sine, amplitude: 0.30, period: 14.0}]
  j2: [{type: sine, amplitude: 0.20, period: 11.0, phase_deg: 40}]
  j3: [{type: sine, amplitude: 0.25, period: 9.0, phase_deg: 100}]
tendons:
  "*/t1": [{type: sine, mean: 2.0, amplitude: 2.0, period: 7.0}]
  "*/t3": [{type: sine, mean: 2.0, amplitude: 2.0, period: 7.0, phase_deg: 180}]
  "*/t2": [{type: sine, mean: 1.5, amplitude: 1.5, period: 11.0, phase_deg: 60}]
  "*/t4": [{type: sine, mean: 1.5, amplitude: 1.5, period: 11.0, phase_deg: 240}]
tip_force:
  - {type: pulse, start: 6.0, end: 14.0, ramp: 1.5, value: [0.0, 0.15, -0.05]}
tip_moment: []
