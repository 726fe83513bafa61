""" Static transform publisher acquired via MoveIt 2 hand-eye calibration """
""" EYE-TO-HAND: panda_link0 -> cam_left_color_optical_frame """
from launch import LaunchDescription
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    nodes = [
        Node(
            package="tf2_ros",
            executable="static_transform_publisher",
            output="log",
            arguments=[
                "--frame-id",
                "panda_link0",
                "--child-frame-id",
                "cam_left_color_optical_frame",
                "--x",
                "0.42",
                "--y",
                "-0.1",
                "--z",
                "0.95",
                "--qx",
                "0.10056",
                "--qy",
                "-0.703918",
                "--qz",
                "0.201119",
                "--qw",
                "0.67375",
                # "--roll",
                # "-1.64668",
                # "--pitch",
                # "-1.42219",
                # "--yaw",
                # "2.07783",
            ],
        ),
    ]
    return LaunchDescription(nodes)
