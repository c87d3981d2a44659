"""The wire: what the nodes send and receive, and how the graph is named.

* :mod:`.names`: topic names, message types, QoS profiles, bag metadata keys;
* :mod:`.frames`: stamps, frames and orientations;
* :mod:`.pose`, :mod:`.detection`, :mod:`.twist`, :mod:`.status`: one codec per message type
  (message objects and their CDR bytes <-> the core's values);
* :mod:`.viz`: RViz markers and the density grid;
* :mod:`.params`: ROS parameters <-> the core's settings;
* :mod:`.types`: the rosbags typestore with ``coverage_interfaces``;
* :mod:`.runtime`: every node's main loop; :mod:`.dds`: the DDS environment of a graph.

Codecs never raise on bad message contents: they return a one-line reason.
"""
