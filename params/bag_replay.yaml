# Bag player (bag_replay). Run:
#   bag_replay BAG --ros-args --params-file params/bag_replay.yaml
#   iann-mppi bag play BAG [--rate 2] [--loop] [--topics ...] [--remap /a:=/b]
# Command-line flags override these values. Every key is optional (defaults = the values
# below); an unknown key or a wrong type stops the node at start-up with the key named.
# '/**': applies to bag_replay under any namespace and node name (-r __ns:=/car1, -r __node:=...);
# given to another node, its keys are unknown there and stop that node.
/**:
  ros__parameters:
    bag: ""                    # bag directory or .mcap file (or the positional argument)
    rate: 1.0                  # playback speed factor (2.0 = twice as fast)
    loop: false                # start over at the end until stopped
    start_offset_s: 0.0        # skip the bag's first seconds [s]
    # topics: [/traffic_state]            # play only these (default: all recorded topics)
    # remap: ["/control_command:=/recorded_command"]   # rename topics, old:=new
    clock: true                # publish /clock with the bag time (the recorded /clock is
                               # then not replayed unless listed in topics)
    clock_hz: 40.0             # /clock rate [Hz]
    wait_for_subscribers_s: 1.0  # wait up to this long for every publisher to be matched [s]
