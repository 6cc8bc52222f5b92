# The childroom scene: a furnished 6 x 6 x 3 m room, flown inside.
name: childroom
kind: indoor
geometry: childroom.obj
flight_volume: {min: [-2.7, -2.7, 0.4], max: [2.7, 2.7, 2.6]}
evaluation_box: {min: [-3.0, -3.0, 0.0], max: [3.0, 3.0, 3.0]}
scene_center: [0.0, 0.0, 1.5]
start: {position: [0.0, -0.2, 1.5], yaw_deg: 90.0}
planning:
  l_s: 1.0
  l_res: 0.1
  l_step: 0.2
  d_n: 0.5
  d_f: 6.0
  n_pitch: 5
  n_yaw: 12
  pitch_range_deg: 60.0
  yaw_range_deg: 360.0
  full_yaw_circle: true
  d_min: 1.5
  d_max: 3.5
  l_view: 0.6
  goal_tolerance: 0.1
  truncation: 0.3   # reference code: 0.5; 3 voxels keeps thin parts (eaves, posts) from
                    # casting a 0.5 m occupied band into free space (better ray-cast depth)
  inflation: 0.4
view_budget: 40
camera: {width: 400, height: 400, fov_y_deg: 67.38, depth_min: 0.1, depth_max: 10.0}
depth_noise: realsense_l515
heldout: {kind: free_space, count: 320, clearance: 1.0, max_pitch_deg: 30.0, seed: 0}
lights:
  - {direction: [-0.785, -0.453, -0.423], intensity: 0.6}
  - {direction: [0.785, -0.453, -0.423], intensity: 0.6}
  - {direction: [0.000, 0.906, -0.423], intensity: 0.6}
  - {direction: [0.0, 0.0, 1.0], intensity: 0.35}
background_rgb: [0.1, 0.1, 0.1]
completion_threshold: 0.05
fine_voxel: 0.02   # the paper's TSDF resolution for AEP / IPP (Sec. IV)
vehicle_clearance: 0.25
