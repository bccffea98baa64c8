# movitd demo: the simulated camera (rendered infant, reference marker and four bracelets)
# streaming JSON frame records to 127.0.0.1:5005. Run:  movitd run --config config/demo.yaml
# Watch it:  movitd listen --udp 5005
camera:
  backend: synthetic
  # no calibration file: the nominal OV5647 (Pi camera v1) at the sensor mode below
  mode: [1296, 972]
  fps: 30
  gain: 6.0            # a dim room: the short exposure the speed budget asks for needs gain
  synthetic:
    seed: 1
    realtime: true
    illumination: 0.35   # with gain 6 at the budget's 4.8 ms, paper white reads ~200 of 255
    background: cluttered
    cache_mb: 48         # one crawl cycle rendered once and replayed: the status line shows tracking cost
markers:
  dictionary: DICT_4X4_50
  reference: {id: 0, size_mm: 60}
  bracelets:
    left_wrist:  {ids: [1, 2, 3, 4, 5], diameter_mm: 32}
    right_wrist: {ids: [6, 7, 8, 9, 10], diameter_mm: 32}
    left_ankle:  {ids: [11, 12, 13, 14, 15], diameter_mm: 37}
    right_ankle: {ids: [16, 17, 18, 19, 20], diameter_mm: 37}
motion: {max_speed_mm_s: 304, blur_gamma: 0.5}
outputs:
  - {type: udp, host: 127.0.0.1, port: 5005, format: json}
status: {interval_s: 5}
# the status page for setting up (live view, numbers): http://127.0.0.1:8080/  or, over ssh: movitd status
health: {enabled: true, bind: 127.0.0.1, port: 8080}
