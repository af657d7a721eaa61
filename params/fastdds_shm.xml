<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS participant profile for the node stack on one machine (Fast DDS 2.14, rmw_fastrtps).
  Used by the launchers through FASTRTPS_DEFAULT_PROFILES_FILE (iann-mppi demo,
  launch/merge.launch.py, iann-mppi bench-ros profile option).

  Why: a PredictBatch answer at K = 1500 is 960 KB (plus the 192 KB request). With the default
  transports the built-in shared-memory transport has a 512 KB segment, so such samples are cut
  into 64 KB fragments and reassembled; measured here (BENCHMARKS.md, "PredictBatch round trip")
  that costs several ms and a long tail under load. One 16 MB shared-memory segment with 8 MB
  messages carries each sample whole. UDPv4 stays enabled for peers on other machines (they
  then use it at the usual cost); shared memory is used automatically between local processes.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>iann_shm_large</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
      <maxMessageSize>8388608</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>iann_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="iann_mppi_stack" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>iann_shm_large</transport_id>
        <transport_id>iann_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
