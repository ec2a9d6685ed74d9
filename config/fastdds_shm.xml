<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile for camera images on one host (docs/ros_node.md, "Transport").
     A shared-memory segment of 32 MB instead of 512 KB, so that whole 640x480 and 1280x720
     frames fit, plus UDP for other hosts. Give it to the camera driver (the segment is the
     sender's) and to the localizer node:
       export FASTRTPS_DEFAULT_PROFILES_FILE=/path/to/fastdds_shm.xml
     or: ros2 launch acesel_ros localizer.launch.py fastdds_profile:=/path/to/fastdds_shm.xml -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>acesel_shm</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
      <port_queue_capacity>2048</port_queue_capacity>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>acesel_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="acesel_camera_images" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>acesel_shm</transport_id>
        <transport_id>acesel_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
