# The seed's own image: an angular projection (equal angles per column, the
# beta-slices, and per row, the alpha-slices; SPEC section 2), the table1
# cloud seen from the same eye.
image:
  width: 800
  height: 600
camera:
  projection: angular
  fov_x_deg: 60
  # fov_y_deg: null  -> from the aspect ratio: 45 degrees
  position: [0, 0, -2800]
cloud:
  levels: 8
  seed: 1
