"""quadstep.sim: the paper's closed loop over an unreliable network, software-in-the-loop.

The onboard and master runtimes are the firmware_c C code (through cffi); the plant, the
master device, the human operator and the network are models.  Modules: ``network``
(seeded delay, jitter, loss, bursts, duplication, reordering, blackouts).
"""
