format: morphquad-mission
version: 1
name: demo-circle-morph
description: >
  Paper §IV-C (Fig. 6) as a whole flight: take off, fly four laps of the 0.6 m circle centred at
  (0, 0.6) at 1.2 m (5 s a lap, above the box), folding and stretching during the laps, then
  fly back over the start point and land.
steps:
  - {kind: takeoff, altitude_m: 1.2}
  - {kind: hover, duration_s: 0.5}
  - {kind: circle, centre_m: [0.0, 0.6], altitude_m: 1.2, radius_m: 0.6, period_s: 5, laps: 4, start_phase_deg: -90, at_s: 6.0}
  - {kind: morph, fold_deg: folded, parallel: true, at_s: 13.7}
  - {kind: morph, fold_deg: stretched, parallel: true, at_s: 18.7}
  - {kind: morph, fold_deg: folded, parallel: true, at_s: 22.7}
  - {kind: morph, fold_deg: stretched}
  - {kind: goto, position_m: [-0.6, 0.0, 1.2]}
  - {kind: land}
