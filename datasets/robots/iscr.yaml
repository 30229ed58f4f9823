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
    axial_strain_sigma: 0.0005          # the rod shortens under its tendons: -T/EA, 5e-4 at 25 N; estimated
    axial_strain_process_sigma: 0.0001
    stiffness: {EI: 0.02, GJ: 0.015, EA: 50000, GA: 20000}
    strings:
      - {name: seg1/s1, routing: parallel, radius: 0.010, phase_deg: 0, sigma: 0.0001}
      - {name: seg1/s2, routing: helical, radius: 0.010, phase_deg: 90, turns: 1.0, sigma: 0.0001}
      - {name: seg1/s3, routing: parallel, radius: 0.010, phase_deg: 180, end: 0.125, sigma: 0.0001}
      - {name: seg1/s4, routing: helical, radius: 0.010, phase_deg: 270, turns: -0.75, sigma: 0.0001}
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
    axial_strain_sigma: 0.0005          # the rod shortens under its tendons: -T/EA, 5e-4 at 25 N; estimated
    axial_strain_process_sigma: 0.0001
    stiffness: {EI: 0.012, GJ: 0.009, EA: 40000, GA: 16000}
    strings:
      - {name: seg2/s1, routing: parallel, radius: 0.008, phase_deg: 0, sigma: 0.0001}
      - {name: seg2/s2, routing: helical, radius: 0.008, phase_deg: 90, turns: 1.0, sigma: 0.0001}
      - {name: seg2/s3, routing: parallel, radius: 0.008, phase_deg: 180, end: 0.10, sigma: 0.0001}
      - {name: seg2/s4, routing: helical, radius: 0.008, phase_deg: 270, turns: -0.75, sigma: 0.0001}
    tendons:
      - {name: seg2/t1, routing: parallel, radius: 0.012, phase_deg: 45, sigma: 0.0005}
      - {name: seg2/t2, routing: parallel, radius: 0.012, phase_deg: 135, sigma: 0.0005}
      - {name: seg2/t3, routing: parallel, radius: 0.012, phase_deg: 225, sigma: 0.0005}
      - {name: seg2/t4, routing: parallel, radius: 0.012, phase_deg: 315, sigma: 0.0005}
