parameters:
  eye_on_hand: false
  freehand_robot_movement: false
  move_group: manipulator
  move_group_namespace: /
  namespace: /sample_eye_on_base/
  robot_base_frame: base_link
  robot_effector_frame: tool0
  tracking_base_frame: camera_color_optical_frame
  tracking_marker_frame: aruco_marker_frame
transformation:
  qw: 0.0
  qx: 1.0
  qy: 0.0
  qz: 0.0
  x: 0.45
  y: 0.0
  z: 0.8
