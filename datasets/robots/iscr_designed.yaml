# Strings routed by `iscr-fusion design --robot datasets/robots/iscr.yaml --out datasets/robots/iscr_designed.yaml --strings 10 --shapes 24 --criterion tip --routing helical --starts 8 --seed 2 --axial-strain 0.00025 --bend-deg 60`
# (criterion tip, workspace: the straight robot and 24 random shapes of about 60 deg). Predicted robot tip std [mm], all sensors + prior,
# straight / bent median / bent max: before 11.13 / 13.56 / 17.07, after 5.25 / 5.64 / 6.43.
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
      - {name: seg1/s1, routing: helical, radius: 0.01, phase_deg: 133.996, turns: 1.0, end: 0.243485, sigma: 0.0001}
      - {name: seg1/s2, routing: helical, radius: 0.01, phase_deg: 240.933, turns: 1.0, sigma: 0.0001}
      - {name: seg1/s3, routing: helical, radius: 0.01, phase_deg: 255.943, turns: 1.0, sigma: 0.0001}
      - {name: seg1/s4, routing: helical, radius: 0.01, phase_deg: 6.67506, turns: 0.380143, end: 0.10724, sigma: 0.0001}
      - {name: seg1/s5, routing: helical, radius: 0.01, phase_deg: 21.6851, turns: 0.380143, end: 0.124056, sigma: 0.0001}
      - {name: seg1/s6, routing: helical, radius: 0.01, phase_deg: 38.042, turns: 0.372603, end: 0.14067, sigma: 0.0001}
      - {name: seg1/s7, routing: helical, radius: 0.01, phase_deg: 73.9559, turns: 0.321759, end: 0.166897, sigma: 0.0001}
      - {name: seg1/s8, routing: helical, radius: 0.01, phase_deg: 88.9659, turns: 0.321759, end: 0.182265, sigma: 0.0001}
      - {name: seg1/s9, routing: helical, radius: 0.01, phase_deg: 103.976, turns: 0.375959, end: 0.214799, sigma: 0.0001}
      - {name: seg1/s10, routing: helical, radius: 0.01, phase_deg: 118.986, turns: 0.601489, sigma: 0.0001}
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
      - {name: seg2/s1, routing: helical, radius: 0.008, phase_deg: 103.417, turns: 0.0434334, end: 0.1677, sigma: 0.0001}
      - {name: seg2/s2, routing: helical, radius: 0.008, phase_deg: 198.018, turns: -0.473374, end: 0.0855576, sigma: 0.0001}
      - {name: seg2/s3, routing: helical, radius: 0.008, phase_deg: 213.028, turns: -0.473374, end: 0.101693, sigma: 0.0001}
      - {name: seg2/s4, routing: helical, radius: 0.008, phase_deg: 228.038, turns: -0.473374, end: 0.117828, sigma: 0.0001}
      - {name: seg2/s5, routing: helical, radius: 0.008, phase_deg: 243.048, turns: -0.21527, end: 0.124133, sigma: 0.0001}
      - {name: seg2/s6, routing: helical, radius: 0.008, phase_deg: 258.058, turns: 0.177715, end: 0.0756312, sigma: 0.0001}
      - {name: seg2/s7, routing: helical, radius: 0.008, phase_deg: 273.068, turns: 0.177715, end: 0.0685507, sigma: 0.0001}
      - {name: seg2/s8, routing: helical, radius: 0.008, phase_deg: 288.078, turns: 0.177715, end: 0.0614701, sigma: 0.0001}
      - {name: seg2/s9, routing: helical, radius: 0.008, phase_deg: 73.3972, turns: -1.0, sigma: 0.0001}
      - {name: seg2/s10, routing: helical, radius: 0.008, phase_deg: 88.4072, turns: -0.264125, sigma: 0.0001}
    tendons:
      - {name: seg2/t1, routing: parallel, radius: 0.012, phase_deg: 45, sigma: 0.0005}
      - {name: seg2/t2, routing: parallel, radius: 0.012, phase_deg: 135, sigma: 0.0005}
      - {name: seg2/t3, routing: parallel, radius: 0.012, phase_deg: 225, sigma: 0.0005}
      - {name: seg2/t4, routing: parallel, radius: 0.012, phase_deg: 315, sigma: 0.0005}
