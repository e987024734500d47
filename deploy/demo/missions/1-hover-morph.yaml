format: morphquad-mission
version: 1
name: demo-hover-morph
description: >
  Paper §IV-B (Fig. 5) as a whole flight: take off, hover at 1.0 m over the start point while the
  servo folds the arms (0° → 50°) and stretches them again twice, then land. The experiment's
  time 0 is mission time 5 s.
steps:
  - {kind: takeoff, altitude_m: 1.0}
  - {kind: hover, duration_s: 20.0, at_s: 5.0}
  - {kind: morph, servo_deg: 50, parallel: true, at_s: 7.85}
  - {kind: morph, servo_deg: 0, parallel: true, at_s: 12.85}
  - {kind: morph, servo_deg: 50, parallel: true, at_s: 17.85}
  - {kind: morph, servo_deg: 0, parallel: true, at_s: 22.85}
  - {kind: land}
