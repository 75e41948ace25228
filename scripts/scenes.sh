# The real-time scenes of scripts/ab.sh and scripts/trial.sh, by name:
# `scene_args NAME` sets the array `args` to its bench arguments (table1,
# fast renderer) or fails on an unknown name. Sourced, not run.
#   l6_2t l8_2t l8_1t l10_2t lod_2t hd_2t (the default set), l6_1t hd_1t,
#   eye_2t eye_1t (the eye inside the cloud's leaves, at its centre)
default_scenes=(l6_2t l8_2t l8_1t l10_2t lod_2t hd_2t)
scene_args() {
  case $1 in
    l6_2t) args=(--levels 6 --threads 2);;
    l8_2t) args=(--levels 8 --threads 2);;
    l8_1t) args=(--levels 8 --threads 1);;
    l6_1t) args=(--levels 6 --threads 1);;
    hd_1t) args=(--levels 8 --threads 1 --set image.width=1920 --set image.height=1080);;
    l10_2t) args=(--levels 10 --threads 2);;
    lod_2t) args=(--levels 10 --threads 2 --set render.lod_pixel_fraction=8);;
    hd_2t) args=(--levels 8 --threads 2 --set image.width=1920 --set image.height=1080);;
    eye_2t) args=(--levels 8 --threads 2 --set 'camera.position=[0,0,0]');;
    eye_1t) args=(--levels 8 --threads 1 --set 'camera.position=[0,0,0]');;
    *) echo "unknown scene $1" >&2; return 2;;
  esac
}
