"""Bundled SITL plant: a PX4-compatible MAVLink autopilot over UDP in front of rigid-body
quadrotor dynamics (JSBSim or an exact RK4 of the paper's eqs. 2-5), with the paper's predictive
inner attitude loop, disturbances and gyro noise.

Contract with the offboard daemon and other clients (kept exactly)
------------------------------------------------------------------
* ``sitl`` with no arguments serves instance 0 like a PX4 SITL: the offboard link binds UDP
  127.0.0.1:14580 and sends to 127.0.0.1:14540; the ground-station link binds 18570 and sends
  to 14550. Instance i (``--instance``) adds i to every port and uses sysid i+1 (compid 1).
  Loopback by default (``--bind-host`` to change). ``--offboard-port``, ``--offboard-remote-port``,
  ``--gcs-port``, ``--gcs-remote-port`` override each port; 0 = pick a free one.
* At startup ``sitl`` prints one machine-readable line, flushed, e.g.
  ``SITL READY offboard=127.0.0.1:14580 gcs=127.0.0.1:18570 sysid=1``.
* Each link latches the first client address it hears and keeps sending there (a second
  source port gets nothing back, though its messages are handled); before any client is heard
  it sends to its default remote port.
* Several MAVLink 2 frames may share one UDP datagram (as PX4 does); parse whole datagrams.
* Clocks: ``--clock realtime`` (``--speed F``) or ``--clock lockstep``: the plant advances exactly
  one control period (``--lockstep-period-s``, default 0.01 s, a whole number of inner steps)
  per SET_ATTITUDE_TARGET received on the offboard link, and emits the telemetry due in that
  period before reading the next datagram; commands, parameters and requests are answered at
  once without advancing time; if no setpoint arrives for ``--lockstep-timeout-s`` wall seconds
  (default 0.2) it advances on its own at real time (so COM_OF_LOSS_T works and a silent client
  cannot hang it). Lockstep also advances while landed/disarmed (any SET_ATTITUDE_TARGET ticks).
  After SET_MESSAGE_INTERVAL(LOCAL_POSITION_NED, 10000 us) exactly one LOCAL_POSITION_NED goes
  out per 10 ms period. Same seed and same inputs give identical telemetry.
* Every time_boot_ms / time_usec is simulated time.
* PX4 facts honoured (docs/PX4-WIRE-FACTS.md): mode encodings, arming and offboard rules,
  COM_OF_LOSS_T failsafe with COM_OBL_RC_ACT, landed states, COM_DISARM_LAND, STATUSTEXT texts
  (only to links that heard a GCS-type heartbeat, 50-char chunks), REQUEST_MESSAGE answers
  before the ACK, INT32 parameters bytewise. The simulation starts facing north, landed, with a
  3 s boot (system_status UNINIT, arming refused) unless ``--boot-s`` says otherwise.

* Optional (off by default): ``--signing-key FILE`` requires MAVLink 2 signing on both links
  (``offboard.link.signing``); ``--fault KEY=VALUE`` injects seeded faults (``sitl.faults``:
  loss, latency/jitter, duplication, reordering on the offboard link; telemetry freeze, gyro
  bias step, thrust loss, gust). In lockstep with downlink faults, time advances once per newest
  delivered LOCAL_POSITION_NED, on the setpoint stamped with that sample's time_boot_ms.

In-process API (for tests and ``offboard sim``)::

    from sitl.server import Sitl, SitlConfig
    from sitl.autopilot import SimConfig
    sitl = Sitl(SitlConfig(sim=SimConfig(), clock="lockstep", offboard_port=0, gcs_port=0,
                           offboard_remote_port=client_port)).start()
    sitl.offboard_port, sitl.gcs_port     # the bound ports
    sitl.start_thread()                   # serve in a thread (or sitl.serve_forever())
    ...
    sitl.stop()

or drive it by hand without a clock: ``sitl.poll(timeout_s)`` handles waiting datagrams and
``sitl.step_period()`` advances one period and emits telemetry. ``sitl.sim`` is the pure
simulation (`sitl.autopilot.Simulation`): ``sim.state`` is the true plant state (ENU/FLU).
"""
