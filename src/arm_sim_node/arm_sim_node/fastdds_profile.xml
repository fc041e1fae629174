<?xml version="1.0" encoding="UTF-8" ?>
<!-- The project's Fast DDS profile (arm_sim_node.dds): the built-in transports (shared
     memory + UDPv4), with an 8 MiB shared-memory segment instead of 512 KiB and 4 MiB UDP
     socket buffers (the kernel caps them at net.core.rmem_max / wmem_max). A batch table
     of 12,221 episodes is ~0.8 MB; a segment smaller than a sample makes the writer wait
     for the reader to release fragments: a 0.8 MB round trip took 16-19 ms, with this
     segment 3 ms. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>xcsf_arm_shm</transport_id>
      <type>SHM</type>
      <segment_size>8388608</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>xcsf_arm_udp</transport_id>
      <type>UDPv4</type>
      <!-- between hosts: room for a generation (~3.6 MB at the paper's scale) -->
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="xcsf_arm_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>xcsf_arm_shm</transport_id>
        <transport_id>xcsf_arm_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
