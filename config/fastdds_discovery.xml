<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS discovery profile of robust_adaptive_control (docs/demo.md, "Start-up").

  The only change to Fast DDS's defaults: a new participant announces itself 40 times, every
  0.1 s (the default: 5 times), before it falls back to one announcement per 3 s. Nodes started
  a second or two apart on a busy machine then find each other within a few tenths of a second
  instead of at the next 3 s announcement. The demo and the tests point
  FASTRTPS_DEFAULT_PROFILES_FILE here unless it is set already; use it for your own runs the
  same way (it changes nothing once the nodes have matched).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="robust_adaptive_control_discovery" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <initialAnnouncements>
            <count>40</count>
            <period>
              <sec>0</sec>
              <nanosec>100000000</nanosec>
            </period>
          </initialAnnouncements>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
