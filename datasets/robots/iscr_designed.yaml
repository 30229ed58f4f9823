# Strings routed by `iscr-fusion design --robot datasets/robots/iscr.yaml --out datasets/robots/iscr_designed.yaml --strings 10 --shapes 24 --criterion tip --routing helical --starts 16 --seed 0 --axial-strain 0.00025 --bend-deg 60`
# (criterion tip, workspace: the straight robot and 24 random shapes of about 60 deg). Predicted robot tip std [mm], all sensors + prior,
# straight / bent median / bent max: before 11.13 / 13.68 / 16.84, after 5.53 / 5.55 / 6.61.
# ISCR-like default robot: three revolute joints at the base, then two tendon-actuated
# continuum segments, each with 4 string potentiometers and 4 actuation tendons.
# Conventions: see datasets/README.md (units SI: m, rad, s; curvature 1/m).
# Modes [2, 2, 1] (constant + linear bending, constant torsion): with 4 strings and 4 tendons
# every mode is observable (`iscr-fusion analyze --robot datasets/robots/iscr.yaml`); with
# [3, 3, 1] one direction would be left to the prior.
name: iscr
base_frame: base
topics:
  strings: /iscr/strings
  joints: /joint_states
chain:
  - type: revolute
    name: j1
    axis: [0, 0, 1]
    origin: [0, 0, 0.10, 0, 0, 0]
    encoder_sigma: 0.0005
    process_sigma: 0.5
  - type: revolute
    name: j2
    axis: [0, 1, 0]
    origin: [0, 0, 0.15, 0, 0, 0]
    encoder_sigma: 0.0005
    process_sigma: 0.5
  - type: revolute
    name: j3
    axis: [0, 1, 0]
    origin: [0, 0, 0.30, 0, 0, 0]
    encoder_sigma: 0.0005
    process_sigma: 0.5
  - type: continuum
    name: seg1
    origin: [0, 0, 0.05, 0, 0, 0]
    length: 0.25
    modes: [2, 2, 1]
    prior_sigma: [10.0, 10.0, 2.0]
    process_sigma: [3.0, 3.0, 1.0]
    stiffness: {EI: 0.02, GJ: 0.015, EA: 50000, GA: 20000}
    strings:
      - {name: seg1/s1, routing: helical, radius: 0.01, phase_deg: 337.301, turns: 0.404238, end: 0.12846, sigma: 0.0001}
      - {name: seg1/s2, routing: helical, radius: 0.01, phase_deg: 8.04032, turns: 0.319208, end: 0.143771, sigma: 0.0001}
      - {name: seg1/s3, routing: helical, radius: 0.01, phase_deg: 35.5164, turns: 0.361663, end: 0.183224, sigma: 0.0001}
      - {name: seg1/s4, routing: helical, radius: 0.01, phase_deg: 50.5264, turns: 0.361663, end: 0.199553, sigma: 0.0001}
      - {name: seg1/s5, routing: helical, radius: 0.01, phase_deg: 65.5364, turns: 0.582837, sigma: 0.0001}
      - {name: seg1/s6, routing: helical, radius: 0.01, phase_deg: 80.5464, turns: 1.0, end: 0.21538, sigma: 0.0001}
      - {name: seg1/s7, routing: helical, radius: 0.01, phase_deg: 95.5564, turns: 1.0, sigma: 0.0001}
      - {name: seg1/s8, routing: helical, radius: 0.01, phase_deg: 197.076, turns: 1.0, sigma: 0.0001}
      - {name: seg1/s9, routing: helical, radius: 0.01, phase_deg: 212.086, turns: 1.0, sigma: 0.0001}
      - {name: seg1/s10, routing: helical, radius: 0.01, phase_deg: 322.291, turns: 0.404238, end: 0.110964, sigma: 0.0001}
    tendons:
      - {name: seg1/t1, routing: parallel, radius: 0.015, phase_deg: 45, sigma: 0.0005}
      - {name: seg1/t2, routing: parallel, radius: 0.015, phase_deg: 135, sigma: 0.0005}
      - {name: seg1/t3, routing: parallel, radius: 0.015, phase_deg: 225, sigma: 0.0005}
      - {name: seg1/t4, routing: parallel, radius: 0.015, phase_deg: 315, sigma: 0.0005}
  - type: continuum
    name: seg2
    origin: [0, 0, 0.01, 0, 0, 0]
    length: 0.20
    modes: [2, 2, 1]
    prior_sigma: [10.0, 10.0, 2.0]
    process_sigma: [3.0, 3.0, 1.0]
    stiffness: {EI: 0.012, GJ: 0.009, EA: 40000, GA: 16000}
    strings:
      - {name: seg2/s1, routing: helical, radius: 0.008, phase_deg: 58.3027, turns: -0.569107, sigma: 0.0001}
      - {name: seg2/s2, routing: helical, radius: 0.008, phase_deg: 73.3127, turns: -0.265497, end: 0.165532, sigma: 0.0001}
      - {name: seg2/s3, routing: helical, radius: 0.008, phase_deg: 88.3227, turns: -0.178141, end: 0.137791, sigma: 0.0001}
      - {name: seg2/s4, routing: helical, radius: 0.008, phase_deg: 103.333, turns: -0.164744, end: 0.125597, sigma: 0.0001}
      - {name: seg2/s5, routing: helical, radius: 0.008, phase_deg: 163.769, turns: -0.388939, end: 0.112565, sigma: 0.0001}
      - {name: seg2/s6, routing: helical, radius: 0.008, phase_deg: 178.779, turns: -0.388939, end: 0.103086, sigma: 0.0001}
      - {name: seg2/s7, routing: helical, radius: 0.008, phase_deg: 193.789, turns: -0.388939, end: 0.0894391, sigma: 0.0001}
      - {name: seg2/s8, routing: helical, radius: 0.008, phase_deg: 307.174, turns: -1.0, sigma: 0.0001}
      - {name: seg2/s9, routing: helical, radius: 0.008, phase_deg: 322.184, turns: -0.559743, end: 0.0834097, sigma: 0.0001}
      - {name: seg2/s10, routing: helical, radius: 0.008, phase_deg: 43.2927, turns: -1.0, sigma: 0.0001}
    tendons:
      - {name: seg2/t1, routing: parallel, radius: 0.012, phase_deg: 45, sigma: 0.0005}
      - {name: seg2/t2, routing: parallel, radius: 0.012, phase_deg: 135, sigma: 0.0005}
      - {name: seg2/t3, routing: parallel, radius: 0.012, phase_deg: 225, sigma: 0.0005}
      - {name: seg2/t4, routing: parallel, radius: 0.012, phase_deg: 315, sigma: 0.0005}
