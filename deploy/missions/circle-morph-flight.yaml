format: morphquad-mission
version: 1
name: circle-morph-flight
description: >
  The circle-morph experiment as a whole flight from the floor: take off, fly the circle of
  §IV-C (start stretched at the origin, change configuration 7.7 s, 12.7 s and 16.7 s into the
  circle), land and disarm. The circle starts at mission time 6 s whatever the take-off took.
steps:
  - {kind: takeoff, altitude_m: 1.2}
  - {kind: hover, duration_s: 0.5}
  - {kind: circle, centre_m: [0.0, 0.6], altitude_m: 1.2, radius_m: 0.6, period_s: 5, laps: 4, start_phase_deg: -90, at_s: 6.0}
  - {kind: morph, fold_deg: folded, parallel: true, at_s: 13.7}
  - {kind: morph, fold_deg: stretched, parallel: true, at_s: 18.7}
  - {kind: morph, fold_deg: folded, parallel: true, at_s: 22.7}
  - {kind: morph, fold_deg: stretched}
  - {kind: hover, duration_s: 1.0}
  - {kind: land}
