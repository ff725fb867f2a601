<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of robust_adaptive_control (docs/demo.md, "Start-up"; docs/simulator.md,
  "Real-time scheduling"). Two changes to Fast DDS's defaults:

  - Discovery: a new participant announces itself 40 times, every 0.1 s (the default: 5 times),
    before it falls back to one announcement per 3 s. Nodes started a second or two apart on a
    busy machine then find each other within a few tenths of a second instead of at the next
    3 s announcement (it changes nothing once the nodes have matched).
  - Writers: a reliable writer sends a heartbeat every 0.1 s (the default: 3 s). Measured in
    the realtime demo on 2 CPUs, with the default the simulator saw 6-9 of 5500 states go
    unanswered per run (0.11-0.16 %, 7 runs), one to three steps at a time, at a regular 0.86 s
    period; with 0.1 s, 0-3 (0-0.055 %, 6 runs, interleaved with the former). A node that stops
    waits for its subscribers to acknowledge what it published (the acknowledgement answers a
    heartbeat): 0.03-0.05 s with 0.1 s, 0.5-2 s or more with the default.

  The demo and the tests point FASTRTPS_DEFAULT_PROFILES_FILE here unless it is set already;
  use it for your own runs the same way.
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
  <data_writer profile_name="robust_adaptive_control_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
