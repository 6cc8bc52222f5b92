# The cabin scene: a log cabin on a textured ground, flown around from outside.
# Parameters follow the paper's Table III (l_s ... d_max) and the reference code
# (pitch/yaw spread, truncation, inflation, l_view, goal tolerance).
name: cabin
kind: object
geometry: cabin.obj
flight_volume: {min: [-5.0, -5.0, 0.5], max: [5.0, 5.0, 4.5]}
evaluation_box: {min: [-1.8, -1.9, 0.02], max: [1.8, 1.5, 3.1]}
scene_center: [0.0, 0.0, 1.2]
start: {position: [3.6, 0.0, 1.5], yaw_deg: 180.0}
planning:
  l_s: 3.0
  l_res: 0.1
  l_step: 0.2
  d_n: 0.5
  d_f: 6.0
  n_pitch: 3
  n_yaw: 5
  pitch_range_deg: 10.0
  yaw_range_deg: 20.0
  full_yaw_circle: false
  d_min: 2.5
  d_max: 4.5
  l_view: 2.0
  goal_tolerance: 0.5
  truncation: 0.3   # reference code: 0.5; 3 voxels keeps thin parts (eaves, posts) from
                    # casting a 0.5 m occupied band into free space (better ray-cast depth)
  inflation: 0.6
view_budget: 28
camera: {width: 400, height: 400, fov_y_deg: 67.38, depth_min: 0.1, depth_max: 10.0}
depth_noise: realsense_l515
heldout: {kind: hemisphere, count: 320, radius: 3.0, min_elevation_deg: 5.0, seed: 0}
lights:
  - {direction: [-0.785, -0.453, -0.423], intensity: 0.6}
  - {direction: [0.785, -0.453, -0.423], intensity: 0.6}
  - {direction: [0.000, 0.906, -0.423], intensity: 0.6}
background_rgb: [0.8, 0.9, 1.0]
completion_threshold: 0.01
fine_voxel: 0.01   # the paper's TSDF resolution for AEP / IPP (Sec. IV)
vehicle_clearance: 0.3
