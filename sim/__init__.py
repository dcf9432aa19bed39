"""quadstep.sim: the paper's closed loop over an unreliable network, software-in-the-loop.

The onboard and master runtimes are the firmware_c C code (through cffi); the plant, the
master device, the human operator and the network are models.  Modules: ``network``
(seeded delay, jitter, loss, bursts, duplication, reordering, blackouts).

Simulation core and experiments:

* ``core``: builds ``csrc/qs_sim.c`` with the firmware runtime and the generated code of one
  precision into a cached cffi extension; one ``qs_sim_run`` call simulates a whole run at
  the 1 kHz tick (plant (1)-(2) with rate lag, wind and gusts; motion capture with latency
  and noise; onboard and master runtimes; network replay; PHANToM-like device and human).
* ``scenarios``: the models as frozen dataclasses, ``run_teleop`` / ``run_track`` and their
  metrics; ``fig1_scenario`` (Fig. 1), ``adversarial_scenario`` (Theorem 2.1),
  ``TrackScenario`` (Theorem 1).  A sweep calls ``run_teleop(config, fig1_scenario(
  network=..., plant=...), seed).metrics``.
* ``experiments``: ``run_fig1``, ``run_adversarial``, ``run_tracking`` (optionally writing
  figures, CSV and ``metrics.json``); ``plots``: those files; ``cli``: ``quadstep sim``.
"""
