<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS participant profile of the cdpm_twin processes (msg_docs/topics.md, liveliness).
     The default participant lease is 20 s: a peer killed with kill -9 stays "matched" that
     long, so a node would count a dead safety monitor as a subscriber. With a 1 s lease,
     announced every 0.25 s, peers drop a dead process within ~1 s (measured 0.86 s).
     node_runner points FASTRTPS_DEFAULT_PROFILES_FILE here unless it is set already. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="cdpm_twin_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseDuration><sec>1</sec><nanosec>0</nanosec></leaseDuration>
            <leaseAnnouncement><sec>0</sec><nanosec>250000000</nanosec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
