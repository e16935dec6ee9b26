skill: pick
schema_version: 1
version: 1
taught_at: '2026-12-12T23:38:26Z'
who: demo (scripted hand-guiding in sim)
cell: sim-demo
frame: base
note: shipped demo instance for the sim-demo cell (seed 1, docked at station_a)
params:
  pose: [0.3, -0.52, 0.0075, 3.141593, 0.0, 0.0]
  frame: base
