skill: move_to
schema_version: 1
version: 1
taught_at: '2026-12-12T23:30:25Z'
who: demo (scripted hand-guiding in sim)
cell: sim-demo
frame: base
note: shipped demo instance for the sim-demo cell (seed 1, docked at station_a)
params:
  pose: [0.3, -0.1, 0.3, -3.141592, -0.0, -0.0]
  frame: base
  motion: joint
  speed: null
  acceleration: null
  tolerance: 0.005
