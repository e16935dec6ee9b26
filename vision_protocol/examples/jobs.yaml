# Example job file of the AIMM reference vision server (served when no --config is given).
# Format: docs/vision_protocol.md §12. Images: regenerate with
#   python -m vision_protocol.examples.make_examples
version: 1

cameras:
  demo_conveyor:            # replays the example images in order, cycling
    kind: folder
    path: images
    pattern: "caps_*.png"
  tool_camera:              # the tool (zoom) camera of the simulated cell, loaded only when used;
    kind: sim               # `aimm vision-server --cell CELL.yaml` picks the cell (default: the
    camera: zoom            # packaged sim cell); in-process servers can share the robot's Cell
  fixed_camera:             # the RGB-D camera on the platform mast (colour image)
    kind: sim
    camera: rgbd

detectors:
  rotor_caps:
    description: round rotor caps on the conveyor seen from above (dark on a light belt in the
      example images, orange on the dark belt of the sim cell); pixel centres of the top faces
    camera: demo_conveyor
    tool: circle
    label: rotor_cap
    params:
      min_radius_px: 15
      max_radius_px: 150
      polarity: any
      min_contrast: 40
      accumulator: 18
      min_score: 0.5
      diameter_m: 0.03       # with intrinsics, each detection also gets a 3D position
    min_score: 0.5
    max_results: 20

  rotor_caps_blob:
    description: the same caps found as dark compact blobs (faster, no circle model)
    camera: demo_conveyor
    tool: blob
    label: rotor_cap
    params: {polarity: dark, threshold: 120, min_area_px: 400, max_area_px: 12000, min_circularity: 0.7}
    min_score: 0.5

  rotor_caps_template:
    description: the caps found by normalised cross-correlation with a taught template
    camera: demo_conveyor
    tool: template
    label: rotor_cap
    params: {template: templates/rotor_cap.png, min_score: 0.8, max_results: 20}

  qr_code:
    description: QR codes with their text (and 3D pose when intrinsics and size are known)
    tool: marker
    params: {kind: qr, size_m: 0.05}

  aruco:
    description: ArUco 4x4 markers with their ids
    tool: marker
    params: {kind: aruco, dictionary: DICT_4X4_50, size_m: 0.05}

tests:
  cap_present:
    description: a cap sits in the nest at the image centre (dark pixels fill the ROI)
    camera: demo_conveyor
    tool: presence
    params: {roi: [290, 210, 60, 60], polarity: dark, threshold: 110}
    pass:
      fill_fraction: {min: 0.6}

  cap_colour:
    description: the cap in the nest is the expected dark grey (CIE76 delta E to reference)
    tool: colour
    params: {roi: [305, 225, 30, 30], reference_bgr: [52, 55, 60]}
    pass:
      delta_e: {max: 12}

  cap_count:
    description: exactly three caps on the tray
    tool: circle
    params: {min_radius_px: 15, max_radius_px: 60, polarity: dark, min_contrast: 40, min_score: 0.5}
    pass:
      count: {equals: 3}

  cap_spacing:
    description: distance between the left and the centre cap
    tool: distance
    params:
      a: {tool: circle, label: left, params: {roi: [80, 50, 140, 140], min_radius_px: 15, max_radius_px: 60, polarity: dark}}
      b: {tool: circle, label: centre, params: {roi: [250, 170, 140, 140], min_radius_px: 15, max_radius_px: 60, polarity: dark}}
      m_per_px: 0.0005
    pass:
      distance_px: {min: 200, max: 215}

  image_ok:
    description: trivial check that an image arrived and is not black (used by benchmarks)
    tool: presence
    params: {roi: [0, 0, 4, 4], polarity: light, threshold: 10}
    pass:
      mean_gray: {min: 5}
