<?xml version="1.0" encoding="UTF-8"?>
<!--
  Cyclone DDS counterpart of params/fastdds_shm.xml, for stacks that run
  RMW_IMPLEMENTATION=rmw_cyclonedds_cpp (Autoware's usual middleware; Jazzy ships Cyclone DDS
  0.10). Give it to every node of the stack:
      export CYCLONEDDS_URI=file://$PWD/params/cyclonedds.xml
  and raise the kernel's receive-buffer limit once per machine, else the socket buffer below
  stays at what the kernel allows (Cyclone DDS logs "failed to increase socket receive buffer
  size ... continuing with"; asked as max, not min, so a node still starts):
      sudo sysctl -w net.core.rmem_max=16777216

  UNTESTED HERE with ROS: rmw_cyclonedds_cpp has no PyPI wheel, so this project's venv cannot
  run a node on it, and no PredictBatch timing over Cyclone DDS is claimed. The file was
  checked as a configuration by Cyclone DDS 0.10.5 itself (the Python binding's wheel, the
  release line Jazzy ships): every element known, the values read as intended
  (docs/integration.md, "Middleware").

  Why: a PredictBatch answer at K = 1500 is 960 KB (the request 192 KB). Cyclone DDS sends
  samples over UDP (loopback between local processes) in datagrams of at most MaxMessageSize
  (default 14720 B), so an answer is about 65 datagrams of default size, all arriving at
  once: with the default socket receive buffer they overflow it, and the reliable protocol
  then waits for a retransmission (a latency tail, as the fragmented Fast DDS default showed,
  BENCHMARKS.md "PredictBatch round trip"). Here: 64 KB datagrams (loopback carries them
  whole; on a real network the IP layer fragments them), a socket buffer that holds several
  answers, and a writer history watermark above one answer so a writer does not throttle
  itself in the middle of one.
  Shared memory (Cyclone DDS with iceoryx) is not enabled: it needs the iceoryx RouDi daemon
  running beside the nodes, and its zero-copy path is for fixed-size types, which
  PredictBatch's unbounded sequences are not.
-->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain Id="any">
    <General>
      <MaxMessageSize>65500B</MaxMessageSize>
    </General>
    <Internal>
      <SocketReceiveBufferSize max="16MB"/>
      <Watermarks>
        <WhcHigh>4MB</WhcHigh>
      </Watermarks>
    </Internal>
  </Domain>
</CycloneDDS>
