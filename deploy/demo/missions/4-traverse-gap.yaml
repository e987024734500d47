format: morphquad-mission
version: 1
name: demo-traverse-gap
description: >
  Paper §IV-E (Fig. 9) as a whole flight: take off, fly to the wall at x = 1.5 m, fold (the
  vehicle is 41 cm wide stretched, 32 cm folded; the gap is 43 cm), pass, recover, then fly
  back around the end of the wall (it is 3 m wide) and land where it started.
gaps:
  slot: {centre_m: [1.5, 0.0, 1.0], width_m: 0.43, height_m: 2.0, normal_deg: 0, wall_thickness_m: 0.05}
steps:
  - {kind: takeoff, altitude_m: 1.0}
  - {kind: hover, duration_s: 1.0}
  - {kind: traverse_gap, gap: slot}
  - {kind: hover, duration_s: 2.0}
  - {kind: goto, position_m: [2.3, 1.9, 1.0]}
  - {kind: goto, position_m: [0.7, 1.9, 1.0]}
  - {kind: goto, position_m: [-0.6, 0.0, 1.0]}
  - {kind: land}
