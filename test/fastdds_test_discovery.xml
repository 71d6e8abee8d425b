<?xml version="1.0" encoding="UTF-8" ?>
<!-- The ROS tests' Fast DDS participants (test/conftest_ros.py points FASTRTPS_DEFAULT_PROFILES_FILE here):
     each announces itself every 0.3 s instead of every 3 s, so a node started after the probe is found in
     a fraction of a second; everything else (lease duration, transports, QoS) is Fast DDS's default. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="kinect_ukf_ros_tests" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement>
            <sec>0</sec>
            <nanosec>300000000</nanosec>
          </leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
