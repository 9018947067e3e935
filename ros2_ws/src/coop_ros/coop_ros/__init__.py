"""The rclpy side shared by the project's nodes (the ROS-free cores live in
coop_model, coop_sim, coop_ik and coop_control):

- :mod:`coop_ros.parameters`: declaration from :mod:`coop_model.schema`, the ROS 2
  precedence of files and ``-p``, validated run-time changes, refusal counts;
- :mod:`coop_ros.topics`: the graph's topic names and QoS profiles;
- :mod:`coop_ros.runtime`: a node's ``main`` (one-line start-up errors, signals) and
  the executor loop;
- :mod:`coop_ros.diagnostics`: a refilled DiagnosticArray, a throttle for hot paths;
- :mod:`coop_ros.polled`: a subscription read on demand instead of by an executor;
- :mod:`coop_ros.timeline`: log times on the simulated clock from ``/clock``'s
  receive times (the recorder's and the Foxglove bridge's);
- :mod:`coop_ros.peer_mode`: the check that the simulator and the controller run the
  same ``mode``.
"""
