# One continuum segment on a fixed base, 8 string potentiometers (mixed routings).
name: single_segment
base_frame: base
chain:
  - type: continuum
    name: seg1
    origin: [0, 0, 0, 0, 0, 0]
    length: 0.25
    modes: [3, 3, 1]
    prior_sigma: [10.0, 10.0, 2.0]
    process_sigma: [3.0, 3.0, 1.0]
    stiffness: {EI: 0.02, GJ: 0.015}
    strings:
      - {name: seg1/s1, routing: parallel, radius: 0.010, phase_deg: 0, sigma: 0.0001}
      - {name: seg1/s2, routing: parallel, radius: 0.010, phase_deg: 90, sigma: 0.0001}
      - {name: seg1/s3, routing: parallel, radius: 0.010, phase_deg: 180, end: 0.125, sigma: 0.0001}
      - {name: seg1/s4, routing: parallel, radius: 0.010, phase_deg: 270, end: 0.125, sigma: 0.0001}
      - {name: seg1/s5, routing: helical, radius: 0.010, phase_deg: 45, turns: 1.0, sigma: 0.0001}
      - {name: seg1/s6, routing: helical, radius: 0.010, phase_deg: 225, turns: 1.0, sigma: 0.0001}
      - {name: seg1/s7, routing: parallel, radius: 0.010, phase_deg: 135, end: 0.0625, sigma: 0.0001}
      - {name: seg1/s8, routing: parallel, radius: 0.010, phase_deg: 315, end: 0.1875, sigma: 0.0001}
    tendons:
      - {name: seg1/t1, routing: parallel, radius: 0.015, phase_deg: 0, sigma: 0.0005, bias_sigma: 0.0005}
      - {name: seg1/t2, routing: parallel, radius: 0.015, phase_deg: 90, sigma: 0.0005, bias_sigma: 0.0005}
      - {name: seg1/t3, routing: parallel, radius: 0.015, phase_deg: 180, sigma: 0.0005, bias_sigma: 0.0005}
      - {name: seg1/t4, routing: parallel, radius: 0.015, phase_deg: 270, sigma: 0.0005, bias_sigma: 0.0005}
