<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The Fast DDS profile of g3t_ros: large camera images between processes, without loss.

  Every g3t_ros executable (inference_node, mapper_node, g3t play, g3t replay) uses it unless
  FASTDDS_DEFAULT_PROFILES_FILE (or FASTRTPS_DEFAULT_PROFILES_FILE) is set, or a
  DEFAULT_FASTDDS_PROFILES.xml lies in the working directory.  Give it to the camera driver too:
      export FASTDDS_DEFAULT_PROFILES_FILE=$(g3t dds-profile)
  A best-effort sample is lost when any of its fragments is, and the *sender's* shared-memory
  segment decides that on one host: Fast DDS's default segment is 512 KiB, less than one
  640x480 depth image (1.2 MB), and a 30 Hz RGB-D stream from a process with the default lost
  most images.  See README.md, "Transport".
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <!-- Same host: room for about 25 images of 1.2 MB in flight per process. -->
      <transport_descriptor>
        <transport_id>g3t_shm</transport_id>
        <type>SHM</type>
        <segment_size>33554432</segment_size>
        <port_queue_capacity>1024</port_queue_capacity>
      </transport_descriptor>
      <!-- Other hosts: socket buffers of 4 MiB (Linux caps them at net.core.rmem_max /
           wmem_max; raise those for more).  Unicast only: discovery follows ROS_AUTOMATIC_
           DISCOVERY_RANGE and ROS_STATIC_PEERS as with the default profile. -->
      <transport_descriptor>
        <transport_id>g3t_udp</transport_id>
        <type>UDPv4</type>
        <sendBufferSize>4194304</sendBufferSize>
        <receiveBufferSize>4194304</receiveBufferSize>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="g3t_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>g3t_shm</transport_id>
          <transport_id>g3t_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
    <!-- Reliable writers repair a lost fragment at their next heartbeat (default every 3 s,
         holding back every later sample meanwhile): every 50 ms instead. -->
    <data_writer profile_name="g3t_writer" is_default_profile="true">
      <times>
        <heartbeat_period><sec>0</sec><nanosec>50000000</nanosec></heartbeat_period>
      </times>
    </data_writer>
  </profiles>
</dds>
