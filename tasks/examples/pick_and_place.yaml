# Demo: move two rotor caps from the conveyor into the tray, on the built-in simulated cell.
# Run it with `aimm demo` (or `aimm run tasks/examples/pick_and_place.yaml`); check it with
# `aimm validate tasks/examples/pick_and_place.yaml`. Taught instances: ../../taught/.
task: pick_and_place
description: Pick two rotor caps from the conveyor and place them side by side in the tray.
taught: ../../taught
on_failure: {retry: 1, wait: 0.5, then: call_operator}
steps:
  - skill: gripper_open
  - id: go_home
    skill: move_to
    use: home
  - id: cap1_pick
    skill: pick
    use: pick_cap1
    with: {object: cap1}
  - id: cap1_place
    skill: place
    use: place_tray_1
  - id: cap2_pick
    skill: pick
    use: pick_cap2
    with: {object: cap2}
  - id: cap2_place
    skill: place
    use: place_tray_2
  - id: settle
    skill: wait
    with: {seconds: 0.5}
  - id: back_home
    skill: move_to
    use: home
    with: {motion: joint, speed: 1.5}
