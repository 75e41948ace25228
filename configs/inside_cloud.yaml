# A flight that stays inside the cloud: a slow loop around the centre of the
# base sphere (radius 1000 m) at 300-600 m from it, looking ahead along the
# path. Visibility 100 m, so the view is mostly the nearby puffs and the
# gaps between them. 4 s at 30 fps = 121 frames.
image:
  width: 640
  height: 480
cloud:
  levels: 7
  wind: [2, 0, 0]
  evolution: 0.05
path:
  fps: 30
  keyframes:
    - { t: 0.0, position: [-500, 100, -300], heading_deg: 40, pitch_deg: 0, roll_deg: 10 }
    - { t: 1.0, position: [-100, 150, -550], heading_deg: 100, pitch_deg: 3, roll_deg: 10 }
    - { t: 2.0, position: [450, 200, -250], heading_deg: 160, pitch_deg: 0, roll_deg: 10 }
    - { t: 3.0, position: [450, 150, 300], heading_deg: 230, pitch_deg: -3, roll_deg: 10 }
    - { t: 4.0, position: [-100, 100, 500], heading_deg: 290, pitch_deg: 0, roll_deg: 5 }
output:
  exr: true
  video: inside_cloud.mp4
