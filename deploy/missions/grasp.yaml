format: morphquad-mission
version: 1
name: grasp
description: >
  Paper §IV-D, Fig. 7: hover stretched just above a 12 x 15 x 19 cm box, fold at 1.2 s to
  close the gripper on it, lift it and carry it 1 m along y, unfold at 13.2 s to release it.
  The box's mass (77 g) is in the world, never in the mission: the controller is not told.
objects:
  box: {position_m: [0.0, 0.0, 0.0], size_m: [0.12, 0.15, 0.19]}
steps:
  - {kind: hover, duration_s: 0.7}
  - {kind: grasp, object: box, approach_height_m: 0.0, hold_s: 1.5}
  - {kind: goto, position_m: [0.0, 0.0, 0.6], speed_m_s: 0.3}
  - {kind: goto, position_m: [0.0, 1.0, 0.6], speed_m_s: 0.3}
  - {kind: release, at_s: 13.2, hold_s: 4.0}
