# movitd production configuration for the SIPPC-3 robot: Raspberry Pi 3 + OV5647 (Pi camera v1).
# Installed as /etc/movitd/movitd.yaml; every key is checked at start, a typo stops the service
# with the file, line and key in the journal (journalctl -u movitd).
camera:
  backend: picamera2
  # Intrinsics from `movitd calibrate-camera` (OpenCV FileStorage). Calibrate at the mode below,
  # or at any size of the same field of view (binned modes scale; the 1920x1080 crop does not).
  calibration: /etc/movitd/camera.yml
  # 1296x972 is the OV5647's 2x2-binned full view, up to 43.2 fps.
  mode: [1296, 972]
  fps: 40
  # Manual exposure. Leave exposure_us unset to take it from the speed budget below (eq 3.8);
  # `movitd calibrate-exposure --write` stores the tuned exposure and gain here.
  # exposure_us: 4800
  gain: 4.0
  timeout_s: 2.0
markers:
  dictionary: DICT_4X4_50
  # lower back; size_mm is the black square (6q), the printed face is 8q with its white border
  reference: {id: 0, size_mm: 60}
  # five faces each, face width w = D*tan(pi/5); black square 0.75*w unless face_size_mm is set
  bracelets:
    left_wrist:  {ids: [1, 2, 3, 4, 5], diameter_mm: 32}
    right_wrist: {ids: [6, 7, 8, 9, 10], diameter_mm: 32}
    left_ankle:  {ids: [11, 12, 13, 14, 15], diameter_mm: 37}
    right_ankle: {ids: [16, 17, 18, 19, 20], diameter_mm: 37}
motion:
  max_speed_mm_s: 304   # 95th percentile limb speed of crawling infants
  blur_gamma: 0.5       # blur allowed during one exposure, in grid cells (q)
outputs:
  - {type: serial, port: /dev/serial0, baud: 115200}
  - {type: udp, host: 127.0.0.1, port: 5005, format: json}
  - {type: file, path: /var/lib/movitd/sessions, rotate_mb: 64}
status: {interval_s: 10}
# The read-only status endpoint: http://127.0.0.1:8080/ is the set-up page (live camera view with
# what is tracked drawn on it), /healthz, /status (JSON) and /metrics (Prometheus). From a laptop:
# `ssh -L 8080:127.0.0.1:8080 pi@robot`, or bind 0.0.0.0 with a token_file (an explicit choice).
health: {enabled: true, bind: 127.0.0.1, port: 8080}
