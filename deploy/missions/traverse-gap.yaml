format: morphquad-mission
version: 1
name: traverse-gap
description: >
  Paper §IV-E, Fig. 9: a wall with a 43 cm gap. Stretched the vehicle is 41 cm wide with its
  propellers, folded 32 cm: hover, contract, pass, recover.
gaps:
  slot: {centre_m: [1.0, 0.0, 1.0], width_m: 0.43, height_m: 2.0, normal_deg: 0, wall_thickness_m: 0.05}
steps:
  - {kind: hover, duration_s: 1.0}
  - {kind: traverse_gap, gap: slot}
  - {kind: hover, duration_s: 2.0}
