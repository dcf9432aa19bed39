"""quadstep.teleop: the real Internet link between the master and the onboard processes.

``protocol``: the versioned, authenticated wire format of q(k) and y(k) packets (spec in
docs/protocol.md); ``onboard_process`` / ``master_process``: ``quadstep teleop onboard`` and
``quadstep teleop master`` (docs/teleop.md); ``device``: the haptic-device interface and the
simulated device with the scripted operator; ``process_io``: what the two processes share
(keys, sockets, the fixed-rate loop, the crash-safe log); ``relay`` / ``netem``: the impaired
network between them; ``mavlink``: SET_ATTITUDE_TARGET output of the onboard side.
"""
