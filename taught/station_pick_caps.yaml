skill: vision_pick
schema_version: 1
version: 1
taught_at: '2026-12-12T23:52:06Z'
who: station demo (scripted teaching in sim)
cell: sim-demo
frame: base
note: made by tasks/examples/make_station_demo.py (seed 1, station_a)
params:
  job: rotor_caps_sim
  camera: zoom
  frame: base
  start: [0.2, -0.594, 0.25, 3.141592653589793, 0.0, 0.0]
  end: [0.5, -0.594, 0.25, 3.141592653589793, 0.0, 0.0]
  detection_height: 0.015
  grasp_height: 0.0075
  step: 0.05
  use_angle: false
  approach: 0.08
  object: rotor_cap
  width: 0.0
  force: 40.0
  speed: 0.25
  min_score: 0.0
  deadline: 5.0
  overlap: 0.25
  offset: [-0.00043, -0.000222]
