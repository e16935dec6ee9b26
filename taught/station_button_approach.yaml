skill: move_to
schema_version: 1
version: 1
taught_at: '2026-12-12T23:52:06Z'
who: station demo (scripted teaching in sim)
cell: sim-demo
frame: qr_station_a
note: made by tasks/examples/make_station_demo.py (seed 1, station_a)
params:
  pose: [0.199323, -0.10924, 0.052489, 3.138734, -0.001424, 0.002209]
  frame: qr_station_a
