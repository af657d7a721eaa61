# Bag recorder (bag_recorder). Run:
#   bag_recorder --ros-args --params-file params/bag_recorder.yaml [-p output:=bags/run1]
# Writes a rosbag2-compatible bag directory (metadata.yaml + <name>_0.mcap) that ros2 bag
# info/play, rosbags and the mcap tools read. Every key is optional (defaults = the values
# below); an unknown key or a wrong type stops the node at start-up with the key named.
# Lists: give at least one element or leave the key out (ROS cannot type an empty list).
# '/**': applies to bag_recorder under any namespace and node name (-r __ns:=/car1, -r __node:=...);
# given to another node, its keys are unknown there and stop that node.
/**:
  ros__parameters:
    output: ""                 # bag directory; "" = bags/rosbag2_<YYYY_MM_DD-HH_MM_SS>
    overwrite: false           # replace an existing bag there (--force); never other files
    # topics: [/traffic_state, /control_command]   # record only these (default: all)
    # exclude_topics: [/rosout]                     # never record these
    exclude_regex: ""          # also skip topics fully matching this regular expression
    include_hidden_topics: false  # also record hidden topics (service events, _action/...)
    discovery_period_s: 0.2    # look for new topics this often [s]
    flush_period_s: 0.5        # write buffered messages out this often (<= 1 s) [s]; a
                               # SIGKILL loses at most this much (then: iann-mppi bag reindex)
    chunk_size: 786432         # MCAP chunk size [bytes] (rosbag2's default)
    qos_depth: 100             # history depth of the recording subscriptions
    max_duration_s: 0.0        # stop after this long [s]; 0 = until SIGINT/SIGTERM
    max_messages: 0            # stop after this many messages; 0 = no limit
