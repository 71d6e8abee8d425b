"""ros2 launch kinect_ukf_ros kinect_ukf.launch.py [exercise:=US] [source:=replay] [file:=REC] [rate:=1.0] [loop:=false]

Starts the graph of kinect_ukf_ros.ros.graph (driver, lower_body_filter, upper_body_filter,
merger) with config/nodes.yaml and the arguments as parameter overrides, exactly as
``kinect-ukf launch`` does without launch_ros. At the end of a replay (no loop) the
driver exits and the launch shuts down.

``node_actions_kwargs(...)`` is plain data (no launch import), so a test can check it
against the launcher without launch_ros installed.
"""
from kinect_ukf_ros.ros import graph

ARGUMENTS = {
    "exercise": ("US", "Exercise profile of both filters (2MS, 30SCS, 8FUAG, US or a site's own)."),
    "source": ("replay", "Body source: 'replay' or 'kinect' (Windows, pykinect2)."),
    "file": ("", "Recording to replay; empty: the shipped data/Ges01_wavehand.csv."),
    "rate": ("1.0", "Replay speed factor."),
    "loop": ("false", "Replay: start again at the end."),
}


def node_actions_kwargs(exercise="US", source="replay", file="", rate="1.0", loop="false"):
    """The launch_ros Node(...) keyword arguments of every node, from graph.graph_nodes."""
    specs = graph.graph_nodes(exercise=exercise, source=source, replay_file=file or None, rate=float(rate),
                              loop=str(loop).lower() in ("true", "1", "yes"))
    params_file = str(graph.nodes_yaml_path())
    return [
        {
            "package": graph.PACKAGE,
            "executable": spec.executable,
            "name": spec.name,
            "parameters": [params_file, dict(spec.parameters)],
            "output": "screen",
            "ends_graph": spec.ends_graph,
        }
        for spec in specs
    ]


def _nodes(context, *args, **kwargs):
    from launch.actions import EmitEvent, RegisterEventHandler
    from launch.event_handlers import OnProcessExit
    from launch.events import Shutdown
    from launch.substitutions import LaunchConfiguration
    from launch_ros.actions import Node

    values = {k: LaunchConfiguration(k).perform(context) for k in ARGUMENTS}
    actions = []
    for kw in node_actions_kwargs(**values):
        ends_graph = kw.pop("ends_graph")
        node = Node(**kw)
        actions.append(node)
        if ends_graph:
            actions.append(RegisterEventHandler(OnProcessExit(
                target_action=node, on_exit=[EmitEvent(event=Shutdown(reason="replay finished"))])))
    return actions


def generate_launch_description():
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction

    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=desc)
         for name, (default, desc) in ARGUMENTS.items()]
        + [OpaqueFunction(function=_nodes)]
    )
