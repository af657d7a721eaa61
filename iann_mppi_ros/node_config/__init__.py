"""The nodes' typed configs, one module per node, ROS-free: the library and the tools read a
node's params file (``core.config.load_config``) without importing the node. The simulator's
is ``sim_node/config.py``, the bag nodes' ``bag/config.py``."""
