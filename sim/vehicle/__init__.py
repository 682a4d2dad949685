"""The simulated autopilot: an ArduPlane-like MAVLink vehicle (sysid 1, compid 1) around a SimAircraft."""

# The modules, in the order a frame meets them: ``config`` (VehicleConfig, stream rates, noise, the parameter
# table), ``routing`` (outbox and router between the two links), ``companion_link`` (companion link loss),
# ``commands`` (arming, modes, parameters), ``guided`` (targets and their per-axis timeouts), ``targeting``
# (SET_ATTITUDE_TARGET in, the command flown out), ``lockstep`` (where the lockstep exchange stands),
# ``streams`` (the stream scheduler), ``measurement`` (the measured sample), ``telemetry`` (the message
# builders), ``messages`` (which builder answers which message id), ``core`` (VehicleCore, sans-IO),
# ``report`` (counters and the end-of-run report) and ``pacers`` (run_vehicle: the lockstep and real-time
# drivers, the only sockets). Each name is imported from the module that defines it.
# The command line is ``python -m sim.serve``.
