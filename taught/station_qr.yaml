skill: qr_calibrate
schema_version: 1
version: 1
taught_at: '2026-12-12T23:52:06Z'
who: station demo (scripted teaching in sim)
cell: sim-demo
frame: qr_station_a
note: made by tasks/examples/make_station_demo.py (seed 1, station_a)
params:
  camera: rgbd
  text: AIMM-STATION-A
  code_size: 0.1
  frame: qr_station_a
  method: robust
  frames: 5
  timeout: 10.0
  T_base_camera: [-0.346, -0.203, 0.552, -1.4338200000000003, 1.5437100000000004, -1.047]
  taught_T_base_qr: [0.859895882237156, 0.19949558620850344, 0.30920867875110525, 1.211300848628725, -1.2106953564350367,
    -1.2061427473876998]
  max_shift: 0.15
