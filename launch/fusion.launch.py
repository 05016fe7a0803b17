"""Fusion node + robot_state_publisher (the model's URDF), for a full ROS 2 Jazzy install.

    ros2 launch biomech_ekf fusion.launch.py [params_file:=FILE] [model_file:=MODEL.yaml]
        [use_sim_time:=true]

``params_file`` defaults to the installed ``config/fusion.yaml``. ``model_file`` (if given)
overrides the one of the parameter file; the URDF given to robot_state_publisher is that of the
model the fusion node uses (for the template full body it is generated from the template), so
the TF tree matches the published joint_states.
"""

from __future__ import annotations

from pathlib import Path

from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription


def _share() -> Path:
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("biomech_ekf"))
    except Exception:  # running from the source tree
        return Path(__file__).resolve().parents[1]


def _nodes(context, *args, **kwargs):
    from biomech_ekf.model.body_model import BodyModel
    from biomech_ekf.pipeline.parameters import default_model_file, read_parameter_file

    params_file = LaunchConfiguration("params_file").perform(context)
    model_file = LaunchConfiguration("model_file").perform(context)
    use_sim_time = LaunchConfiguration("use_sim_time").perform(context).lower() in ("1", "true", "yes")
    if not model_file and params_file:
        model_file = str(read_parameter_file(params_file).get("model_file") or "")
    if not model_file:
        model_file = str(default_model_file())
    urdf = BodyModel.load(model_file).urdf_xml

    fusion_parameters: list = [{"model_file": model_file, "use_sim_time": use_sim_time}]
    if params_file:
        fusion_parameters.insert(0, params_file)
    return [
        Node(
            package="biomech_ekf",
            executable="fusion_node",
            name="fusion_node",
            output="screen",
            parameters=fusion_parameters,
        ),
        Node(
            package="robot_state_publisher",
            executable="robot_state_publisher",
            name="robot_state_publisher",
            output="screen",
            parameters=[{"robot_description": urdf, "use_sim_time": use_sim_time}],
        ),
    ]


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "params_file",
                default_value=str(_share() / "config" / "fusion.yaml"),
                description="ROS 2 parameter YAML of the fusion node (see config/fusion.yaml)",
            ),
            DeclareLaunchArgument(
                "model_file",
                default_value="",
                description="Model YAML; empty: the params file's model_file, else the default full body",
            ),
            DeclareLaunchArgument("use_sim_time", default_value="false", description="Use /clock (bag playback)"),
            OpaqueFunction(function=_nodes),
        ]
    )
