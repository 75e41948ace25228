# Budget profiling: a long straight pass beside the cloud at 60 Hz, the
# rate of a flight-simulator channel. 20 s = 1201 frames at 800x600, level
# 8, from 4 km out to 4 km past the cloud, 1.5 km to its side, looking a
# little towards it. Only the timing files are written (no EXR, no video),
# so the report measures the renderer against `timing.budget_ms`; add
# `--set output.exr=true` to include the EXR writer, `--realtime` or
# `--realtime=drop` to run on the 60 Hz clock.
image:
  width: 800
  height: 600
cloud:
  levels: 8
path:
  fps: 60
  keyframes:
    - { t: 0.0, position: [-1500, 100, -4000], heading_deg: 10, pitch_deg: 0, roll_deg: 0 }
    - { t: 20.0, position: [-1500, 100, 4000], heading_deg: 10, pitch_deg: 0, roll_deg: 0 }
output:
  exr: false
  png: false
  video: null
timing:
  budget_ms: 16.667
