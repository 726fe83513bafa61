parameters:
  eye_on_hand: false
  freehand_robot_movement: false
  move_group: manipulator
  move_group_namespace: /
  namespace: /d435_eye_on_base/
  robot_base_frame: /base_link
  robot_effector_frame: tool0
  tracking_base_frame: /camera_color_optical_frame
  tracking_marker_frame: aruco_marker_frame
transformation:
  qw: 0.6737497456694624
  qx: 0.1005596635327556
  qy: -0.7039176447292891
  qz: 0.2011193270655112
  x: 0.42
  y: -0.1
  z: 0.95
