format: morphquad-mission
version: 1
name: demo-grasp
description: >
  Paper §IV-D (Fig. 7) as a whole flight: take off, settle just above the 12 x 15 x 19 cm box,
  fold to close the gripper on it, lift it and carry it 1 m along y and back, set it down where
  it was and unfold to release it, then fly back and land. Watch the mass estimate (Plots): the
  controller is never told the box's mass.
objects:
  box: {position_m: [0.0, 0.0, 0.0], size_m: [0.12, 0.15, 0.19]}
steps:
  - {kind: takeoff, altitude_m: 0.6}
  - {kind: goto, position_m: [0.0, 0.0, 0.6], speed_m_s: 0.3}
  - {kind: hover, duration_s: 1.0}
  - {kind: grasp, object: box, approach_height_m: 0.2, hold_s: 1.5}
  - {kind: goto, position_m: [0.0, 0.0, 0.6], speed_m_s: 0.3}
  - {kind: goto, position_m: [0.0, 1.0, 0.6], speed_m_s: 0.3}
  - {kind: hover, duration_s: 2.0}
  - {kind: goto, position_m: [0.0, 0.0, 0.6], speed_m_s: 0.3}
  - {kind: goto, position_m: [0.0, 0.0, 0.24], speed_m_s: 0.15}
  - {kind: release, hold_s: 2.0}
  - {kind: goto, position_m: [0.0, 0.0, 0.6], speed_m_s: 0.3}
  - {kind: goto, position_m: [-0.6, 0.0, 0.6]}
  - {kind: land}
