"""`ros2 launch ceps_node worker.launch.py ns:=w5 [population_file:=FILE]`

One CEPS evaluation worker, for a host other than the ceps node's: an arm_sim (lockstep)
and an xcsf_policy (use_generation) under namespace /<ns>. Without population_file the
policy loads the population the ceps node publishes on /ceps/population when a run
starts (no file of the ceps host needed). Set the DDS environment first (ceps_node
README, "Workers on another machine"): same ROS_DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE
SUBNET (not LOCALHOST), ROS_STATIC_PEERS where multicast does not pass. The pip-only
equivalent is two `ros_ws/ros2run` command lines (same README section).
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _nodes(context):
    ns = LaunchConfiguration('ns').perform(context).strip('/')
    pop = LaunchConfiguration('population_file').perform(context)
    source = {'population_file': pop} if pop else {'population_topic': '/ceps/population'}
    return [Node(package='arm_sim_node', executable='arm_sim', name='arm_sim', namespace=ns,
                 parameters=[{'mode': 'lockstep'}], output='screen'),
            Node(package='xcsf_policy_node', executable='xcsf_policy', name='xcsf_policy',
                 namespace=ns, parameters=[{'use_generation': True, **source}], output='screen')]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument('ns', description='worker namespace, unique in the ROS domain '
                              '(e.g. w5)'),
        DeclareLaunchArgument('population_file', default_value='',
                              description="a local copy of the population; '' = from "
                              '/ceps/population'),
        OpaqueFunction(function=_nodes),
    ])
