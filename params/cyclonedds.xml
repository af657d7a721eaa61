<?xml version="1.0" encoding="UTF-8"?>
<!--
  Cyclone DDS counterpart of params/fastdds_shm.xml, for stacks that run
  RMW_IMPLEMENTATION=rmw_cyclonedds_cpp (Autoware's usual middleware; Jazzy ships Cyclone DDS
  0.10). Give it to every node of the stack:
      export CYCLONEDDS_URI=file://$PWD/params/cyclonedds.xml
  and raise the kernel's receive-buffer limit once per machine, else the socket buffer below
  is silently capped at the default (about 200 KB, less than one answer):
      sudo sysctl -w net.core.rmem_max=33554432

  UNTESTED HERE: rmw_cyclonedds_cpp has no PyPI wheel, so this project's venv cannot run a
  node on it; the file was checked only as a Cyclone DDS configuration (docs/integration.md,
  "Middleware"). No PredictBatch timing over Cyclone DDS is claimed anywhere.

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
  running beside the nodes, and PredictBatch's unbounded sequences are not a fixed-size type,
  so they would still be serialized.
-->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain Id="any">
    <General>
      <MaxMessageSize>65500B</MaxMessageSize>
    </General>
    <Internal>
      <SocketReceiveBufferSize min="16MB"/>
      <Watermarks>
        <WhcHigh>4MB</WhcHigh>
      </Watermarks>
    </Internal>
  </Domain>
</CycloneDDS>
