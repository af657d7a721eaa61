# One step along a route: the lanelets side by side there (primitives) and the one to drive in
# (preferred_primitive).
autoware_planning_msgs/LaneletPrimitive preferred_primitive
autoware_planning_msgs/LaneletPrimitive[] primitives
