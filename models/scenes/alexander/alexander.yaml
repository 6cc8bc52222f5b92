# The Alexander scene: a large stone building (hall, towers, dome, portico), flown around.
name: alexander
kind: object
geometry: alexander.obj
flight_volume: {min: [-60.0, -60.0, 5.0], max: [60.0, 60.0, 60.0]}
evaluation_box: {min: [-25.0, -20.0, 0.2], max: [25.0, 20.0, 30.5]}
scene_center: [0.0, 0.0, 10.0]
start: {position: [45.0, 0.0, 15.0], yaw_deg: 180.0}
planning:
  l_s: 30.0
  l_res: 1.0
  l_step: 2.0
  d_n: 0.5
  d_f: 80.0
  n_pitch: 3
  n_yaw: 5
  pitch_range_deg: 10.0
  yaw_range_deg: 20.0
  full_yaw_circle: false
  d_min: 30.0
  d_max: 50.0
  l_view: 20.0
  goal_tolerance: 5.0
  truncation: 3.0   # 3 voxels, as in the small scenes
  inflation: 3.0
view_budget: 28
camera: {width: 400, height: 400, fov_y_deg: 67.38, depth_min: 0.5, depth_max: 100.0}
depth_noise: velodyne_vlp16
heldout: {kind: hemisphere, count: 320, radius: 40.0, min_elevation_deg: 5.0, seed: 0}
lights:
  - {direction: [-0.785, -0.453, -0.423], intensity: 0.6}
  - {direction: [0.785, -0.453, -0.423], intensity: 0.6}
  - {direction: [0.000, 0.906, -0.423], intensity: 0.6}
background_rgb: [0.8, 0.9, 1.0]
completion_threshold: 0.15
fine_voxel: 0.2   # the paper's TSDF resolution for AEP / IPP (Sec. IV)
vehicle_clearance: 1.0
