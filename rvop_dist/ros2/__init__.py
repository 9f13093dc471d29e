"""ROS 2 for the exported policy: one robot's node (``node.py``, ``rvop-dist robot``) and a MuJoCo
bridge that stands in for the robots in a closed loop (``sim.py``). Apart from ``rvop_dist.deploy``,
which stays numpy-only: these import rclpy and the ROS message packages (and the bridge MuJoCo)."""
