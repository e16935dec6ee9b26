skill: place
schema_version: 1
version: 1
taught_at: '2026-12-12T23:52:06Z'
who: station demo (scripted teaching in sim)
cell: sim-demo
frame: qr_station_a
note: made by tasks/examples/make_station_demo.py (seed 1, station_a)
params:
  pose: [-0.121488, -0.323198, 0.490651, 1.208427, 1.20563, -1.210181]
  frame: qr_station_a
