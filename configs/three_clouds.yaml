# Three clouds, each its own tree and seed (SPEC section 3: the renderers
# take a list of clouds), seen from a little above, with the sun behind
# the observer's left shoulder.
image:
  width: 960
  height: 540
camera:
  position: [0, 300, -5200]
  pitch_deg: -2
  fov_x_deg: 60
cloud:
  center: [0, 0, 0]
  radius: 1000
  levels: 8
  seed: 1
extra_clouds:
  - center: [-2300, -150, 1200]
    radius: 700
    levels: 7
    seed: 2
  - center: [2100, -250, 600]
    radius: 600
    levels: 7
    seed: 3
    flatten: 0.7
shading:
  sun_direction: [-0.5, 0.7, -0.6]
