<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Optional Fast DDS hardening for gmmkvs_ros on one machine:
  FASTRTPS_DEFAULT_PROFILES_FILE=<share>/config/fastdds_localhost.xml
  * participants use only a UDPv4 transport restricted to 127.0.0.1 plus shared memory
    (no builtin transports), so every socket binds to 127.0.0.1;
  * reliable writers send heartbeats every 0.1 s (default 3 s), so acknowledgements
    (e.g. `gmmkvs replay` waiting for its subscribers) arrive quickly.
  Still set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID. Fast DDS only
  logs a missing or broken file and falls back to its defaults: check the path.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>gmmkvs_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>gmmkvs_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="gmmkvs_loopback_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>gmmkvs_udp_loopback</transport_id>
          <transport_id>gmmkvs_shm</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
    <data_writer profile_name="gmmkvs_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>100000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
