"""The ROS 2 nodes of the project: the central ``controller`` and the ``recorder``.

Thin rclpy nodes: parameters in, subscriptions converted by
:mod:`coverage_controller.interface`, the step in
:class:`coverage_controller.core.loop.ControlLoop`, publishers out.  The
simulated agents' node is :mod:`sim_agents.sim_node`.
"""
