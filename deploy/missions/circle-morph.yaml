format: morphquad-mission
version: 1
name: circle-morph
description: >
  Paper §IV-C, Fig. 6: a 0.6 m circle centred at (0, 0.6) at 1.2 m, 5 s a lap, starting
  stretched at the origin and changing configuration at 7.7 s, 12.7 s and 16.7 s.
steps:
  - {kind: circle, centre_m: [0.0, 0.6], altitude_m: 1.2, radius_m: 0.6, period_s: 5, laps: 4, start_phase_deg: -90}
  - {kind: morph, fold_deg: folded, parallel: true, at_s: 7.7}
  - {kind: morph, fold_deg: stretched, parallel: true, at_s: 12.7}
  - {kind: morph, fold_deg: folded, parallel: true, at_s: 16.7}
  - {kind: morph, fold_deg: stretched}
  - {kind: hover, duration_s: 1}
