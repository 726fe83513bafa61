<launch>
  <!-- The rpy in the comment uses the extrinsic XYZ convention, which is the same as is used in a URDF. See
       http://wiki.ros.org/geometry2/RotationMethods and https://en.wikipedia.org/wiki/Euler_angles for more info. -->
  <!-- xyz="0.42 -0.1 0.95" rpy="1.5976 -1.13868 1.74333" -->
  <node pkg="tf2_ros" type="static_transform_publisher" name="camera_link_broadcaster"
      args="0.42 -0.1 0.95   0.10056 -0.703918 0.201119 0.67375 base_link camera_color_optical_frame" />
</launch>
