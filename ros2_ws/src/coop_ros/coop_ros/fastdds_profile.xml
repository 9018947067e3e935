<?xml version="1.0" encoding="UTF-8" ?>
<!-- The project's Fast DDS participant profile (coop_ros.dds): every node of the graph
     announces itself every 0.25 s instead of every 3 s, so that a node started after
     another (a recorder, then the simulator) is discovered within a fraction of a
     second even when its first announcements are lost; a participant that dies
     without saying so is forgotten after 5 s instead of 20 s.  A reliable writer with
     messages not yet acknowledged asks its readers for their acknowledgements every
     0.05 s instead of every 3 s, so that a message lost on the way is repaired, and an
     ending simulator learns that a recorder in another process holds its last
     messages, within a fraction of a second. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="coop_manipulation" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseAnnouncement><sec>0</sec><nanosec>250000000</nanosec></leaseAnnouncement>
            <leaseDuration><sec>5</sec><nanosec>0</nanosec></leaseDuration>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="coop_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
