<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for the prospective_repair nodes (rmw_fastrtps_cpp reads it through
  FASTRTPS_DEFAULT_PROFILES_FILE; the launch scripts set that variable unless it is set already).

  nackSupressionDuration: Fast DDS's default of 0 makes every reliable writer wake its event
  thread once per message to end the suppression of NACKs for what it just sent, which in lock
  step is thousands of extra thread wake-ups a second that preempt the node's own thread.
  At 50 ms a message mostly finds the timer already running: about 60 wake-ups per 1,000 round
  trips were measured instead of 2,800. The cost: a lost message is repaired up to 50 ms later
  than with the default (and the lock step re-sends on its own after
  resend_timeout).

  heartbeatPeriod: 0.5 s instead of Fast DDS's 3 s. A reader that fell behind (the recorder,
  starved or stopped for a moment) asks for what it missed when it gets a heartbeat, so it is
  repaired from the writer's history within 0.5 s of catching up, long before that history
  (LOCKSTEP_DEPTH messages) runs out; it costs each writer two wake-ups a second.
  Everything else is Fast DDS's default, and each topic's ROS QoS
  (reliability, durability, depth) still applies on top of it.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="prospective_repair_writer" is_default_profile="true">
    <times>
      <nackSupressionDuration>
        <sec>0</sec>
        <nanosec>50000000</nanosec>
      </nackSupressionDuration>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>500000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
