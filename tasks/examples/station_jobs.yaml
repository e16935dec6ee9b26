# Vision jobs for the station demo on the simulated cell (served by `aimm vision-server
# --config tasks/examples/station_jobs.yaml`). The robot uploads its tool-camera images.
# Format: docs/vision_protocol.md §12.
version: 1

cameras:
  station_overview:          # the station's fixed camera: replays the example images (external-camera QC)
    kind: folder
    path: ../../vision_protocol/examples/images
    pattern: "caps_*.png"

detectors:
  rotor_caps_sim:
    description: orange rotor caps (top faces) on the dark conveyor of the sim cell, tool camera
    tool: blob
    label: rotor_cap
    params: {polarity: light, threshold: 110, min_area_px: 300, max_area_px: 150000, min_circularity: 0.8}
    min_score: 0.6
    max_results: 20

tests:
  caps_in_tray:
    description: at least two round caps seen in the tray (tool camera 0.4 m above the tray)
    tool: circle
    params: {min_radius_px: 35, max_radius_px: 95, polarity: light, min_contrast: 30, min_score: 0.5}
    pass:
      count: {min: 2}

  station_cap_present:
    description: the station camera sees a cap in its nest (external camera owned by the server)
    camera: station_overview
    tool: presence
    params: {roi: [290, 210, 60, 60], polarity: dark, threshold: 110}
    pass:
      fill_fraction: {min: 0.6}
