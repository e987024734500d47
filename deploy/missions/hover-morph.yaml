format: morphquad-mission
version: 1
name: hover-morph
description: >
  Paper §IV-B, Fig. 5: hover at 1.0 m while the servo folds the arms (0° → 50°) at 2.85 s and
  12.85 s and stretches them again at 7.85 s and 17.85 s. Starts hovering at the hover point.
steps:
  - {kind: hover, duration_s: 22, position_m: [0.0, 0.0, 1.0]}
  - {kind: morph, servo_deg: 50, parallel: true, at_s: 2.85}
  - {kind: morph, servo_deg: 0, parallel: true, at_s: 7.85}
  - {kind: morph, servo_deg: 50, parallel: true, at_s: 12.85}
  - {kind: morph, servo_deg: 0, parallel: true, at_s: 17.85}
