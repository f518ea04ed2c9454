"""MAVLink link layer of the daemon.

* `address`: connection strings (mavutil and MAVSDK styles) -> `ConnectionSpec`;
* `transport`: UDP/TCP/serial endpoints, one parser, `.tlog` recording (`MavlinkTransport`,
  the `Link` protocol the daemon uses);
* `px4`: PX4 modes, commands, results, type_mask bits, parameter decoding;
* `messages`: builders of the messages the daemon sends;
* `telemetry`: NED/FRD telemetry -> `VehicleState` (ENU/FLU) with rejection counters;
* `protocol`: the PX4 offboard protocol as a pure state machine (the latency benchmark lives in
  `offboard.evaluation.latency`).
"""
