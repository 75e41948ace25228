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
  wind: [4, 0, 1]
  evolution: 0.02
  child_scale: 0.58
  jitter_deg: 45   # SPEC 3 says 30; 45 hides the five-direction pyramid (README)
  flatten: 0.5
  seed: 1
  visibility: 100
render:
  algorithm: fast
  min_transmittance: 0.2
  threads: 0

# The default flight of `cloudslice render` (issue 3): 6 s at 30 fps that
# approaches the cloud, flies through it and out the other side. The cloud
# drifts with the wind and billows (`evolution`). 181 frames at 800x600,
# level 8: about 8 s on the 2-core AMD EPYC Zen 5 of session 29 (EXR +
# video; 35 s on the Intel machine of session 2), well inside two minutes.
path:
  fps: 30
  keyframes:
    - { t: 0.0, position: [-300, 250, -4200], heading_deg: 6, pitch_deg: -3, roll_deg: 0 }
    - { t: 2.0, position: [-120, 150, -2000], heading_deg: 3, pitch_deg: -2, roll_deg: 4 }
    - { t: 3.5, position: [0, 80, 0], heading_deg: 0, pitch_deg: 0, roll_deg: 0 }
    - { t: 5.0, position: [150, 120, 1800], heading_deg: -4, pitch_deg: 2, roll_deg: -5 }
    - { t: 6.0, position: [250, 180, 3200], heading_deg: -8, pitch_deg: 3, roll_deg: 0 }
output:
  dir: null          # out/NAME
  name: null         # the config file's stem: `default`
  exr: true
  video: default.mp4
  png: false
  start_number: 1
  padding: 4
  codec: libx264
  crf: 18
timing:
  budget_ms: 16.667
pipeline:
  channel_capacity: 4
