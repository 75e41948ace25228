# cloudslice built-in default config (embedded in the binary).
# Every field is documented in README.md; omitted fields take their defaults.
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
  child_scale: 0.58
  jitter_deg: 45   # SPEC 3 says 30; 45 hides the five-direction pyramid (README)
  flatten: 0.5
  seed: 1
  visibility: 100
render:
  algorithm: fast
  min_transmittance: 0.2
  threads: 0
