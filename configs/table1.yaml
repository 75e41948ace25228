# The benchmark scene of SPEC section 6 (the seed's Table 1): 800x600 pinhole,
# fov_x 60 deg, one cloud of base radius 1000 m at the origin, eye at
# (0, 0, -2800) looking north, visibility 100 m, seed 1, time 0.
# `cloudslice bench` varies cloud.levels (6, 8, 10) and render.threads.
image:
  width: 800
  height: 600
camera:
  projection: pinhole
  fov_x_deg: 60
  position: [0, 0, -2800]
  heading_deg: 0
  pitch_deg: 0
  roll_deg: 0
cloud:
  center: [0, 0, 0]
  radius: 1000
  levels: 8
  seed: 1
  visibility: 100
render:
  algorithm: fast
  min_transmittance: 0.2
