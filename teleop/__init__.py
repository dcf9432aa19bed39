"""quadstep.teleop: the real Internet link (issue 5, in progress).

``protocol``: the versioned, authenticated wire format of q(k) and y(k) packets (spec in
docs/protocol.md); ``mavlink``: SET_ATTITUDE_TARGET output of the onboard side.
"""
