<?xml version="1.0" encoding="UTF-8" ?>
<!-- The project's UDP-only Fast DDS profile (arm_sim_node.dds, XCSF_ARM_DDS_PROFILE=udp):
     UDPv4 alone, no shared memory, with 4 MiB socket buffers (a generation of the paper's
     population is ~4 MB: with the kernel's 208 KiB default its fragments overflow the
     receive buffer and are sent again). For hosts that must not take the shared-memory
     path (network namespaces of one machine standing in for hosts); the kernel caps the
     buffers at net.core.rmem_max / wmem_max. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>xcsf_arm_udp_only</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="xcsf_arm_udp_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>xcsf_arm_udp_only</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
