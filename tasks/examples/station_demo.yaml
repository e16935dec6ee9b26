# The seed paper's factory scenario (seed 001 §3, Fig. 3-5) on the simulated cell:
#   the reference vision server runs as a separate process (TCP); the platform docks at the
#   station with a random docking error; QR fast calibration measures the station frame; the
#   push switch taught relative to the code is pressed; rotor caps are vision-picked from the
#   conveyor and placed in the tray (taught relative to the code); a QC test checks the tray.
# Run: `aimm demo station_demo` (or `aimm run tasks/examples/station_demo.yaml`).
# Taught instances: ../../taught/station_*.yaml (made by make_station_demo.py).
task: station_demo
description: Dock, QR-calibrate, press the station switch, vision-pick two rotor caps into the tray, QC.
taught: ../../taught
on_failure: {retry: 1, wait: 0.5, then: call_operator}
steps:
  - skill: gripper_open
  - id: travel_pose
    skill: move_to
    use: home
  - id: vision_system
    skill: vision_connect
    with: {start_reference_server: station_jobs.yaml, port: 0, jobs: [rotor_caps_sim, caps_in_tray]}
  - id: dock
    skill: dock
    with: {station: station_a}
  - id: qr_calibration
    skill: qr_calibrate
    use: station_qr
    on_failure: {retry: 2, wait: 0.5, then: call_operator}
  - id: switch_approach
    skill: move_to
    use: station_button_approach
  - id: press_switch
    skill: move_to
    use: station_button_press
  - id: switch_retreat
    skill: move_to
    use: station_button_approach
    with: {motion: linear, speed: 0.1}
  - id: pick_cap_1
    skill: vision_pick
    use: station_pick_caps
  - id: place_cap_1
    skill: place
    use: station_place_1
  - id: pick_cap_2
    skill: vision_pick
    use: station_pick_caps
  - id: place_cap_2
    skill: place
    use: station_place_2
  - id: qc_tray
    skill: quality_control
    use: station_qc_tray
    on_failure: {retry: 2, wait: 1.0, then: call_operator}
  - id: back_home
    skill: move_to
    use: home
