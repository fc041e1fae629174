"""`ros2 launch ceps_node experiment.launch.py [config:=FILE] [workers:=N]`

Starts the system of the experiment on a machine with the ROS 2 command-line tools:
one evaluation worker per namespace /w0../w{N-1} (arm_sim + xcsf_policy), the qops planner
in /w0 and the ceps orchestrator. On the pip-only set-up, `make experiment` starts the
same processes with ceps_node.launcher and runs the pipeline through them.
The worker nodes and ceps respawn (respawn_delay:=S seconds later) when they die: the ceps
node re-queues a dead worker's share and takes the restarted worker back; a restarted ceps
node resumes from its checkpoint when ~/start is called again (resume:=true).
"""
import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _nodes(context):
    config = LaunchConfiguration('config').perform(context)
    workers = int(LaunchConfiguration('workers').perform(context))
    delay = float(LaunchConfiguration('respawn_delay').perform(context))
    params = [config] if config else []
    again = dict(respawn=True, respawn_delay=delay)   # a dead worker or ceps comes back
    nodes = []
    for k in range(workers):
        ns = f'w{k}'
        nodes.append(Node(package='arm_sim_node', executable='arm_sim', name='arm_sim', namespace=ns,
                          parameters=params, output='screen', **again))
        nodes.append(Node(package='xcsf_policy_node', executable='xcsf_policy', name='xcsf_policy',
                          namespace=ns, parameters=params, output='screen', **again))
    nodes.append(Node(package='qops_node', executable='qops', name='qops', namespace='w0',
                      parameters=params, output='screen'))
    nodes.append(Node(package='ceps_node', executable='ceps', name='ceps', parameters=params,
                      output='screen', **again))
    return nodes


def generate_launch_description():
    default_config = os.path.join(os.getcwd(), 'ros_ws', 'config', 'default.yaml')
    return LaunchDescription([
        DeclareLaunchArgument('config', default_value=default_config,
                              description='ROS parameter YAML of every node'),
        DeclareLaunchArgument('workers', default_value='2', description='evaluation workers'),
        DeclareLaunchArgument('respawn_delay', default_value='1.0',
                              description='seconds before a dead worker or ceps node restarts'),
        OpaqueFunction(function=_nodes),
    ])
