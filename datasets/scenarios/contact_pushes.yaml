# Contact-like pushes: short (1.2 s) raised-cosine pushes on the tip every 4 s, from changing
# directions, while the tendons hold a steady bend.
name: contact_pushes
description: Steady tendon bend with 1.2 s contact pushes at the tip every 4 s.
duration: 20.0
joints:
  j1: [{type: sine, amplitude: 0.15, period: 16.0}]
tendons:
  "*/t1": [{type: constant, value: 3.0}]
  "*/t2": [{type: constant, value: 1.0}]
  "*/t3": [{type: constant, value: 0.5}]
  "*/t4": [{type: constant, value: 1.0}]
tip_force:
  - {type: pushes, times: [2.0, 10.0, 18.0], duration: 1.2, value: [0.12, 0.0, 0.0]}
  - {type: pushes, times: [6.0, 14.0], duration: 1.2, value: [0.0, -0.12, 0.0]}
tip_moment:
  - {type: pushes, times: [8.0], duration: 1.5, value: [0.0, 0.0, 0.004]}
