"""The system under control, described once for every path that moves a joint: the subject,
the exoskeleton, the patient, the actuators and the sensors (:class:`SimulationSetup`), the
simulated leg that advances one control tick at a time (:class:`SimulatedLeg`), and the record
of a run (:class:`SimulationResult`).

It sits below the estimators, the controllers, the loop, the drive emulator and the simulator,
so each of them reads the same description without importing any of the others.

Modules, one job each:

* :mod:`~controller.system.setup` — :class:`SimulationSetup` and the sensors, and the leg
  model and reference grid they determine;
* :mod:`~controller.system.patient` — the simulated patient and its presets;
* :mod:`~controller.system.actuator` — the ideal torque source and the knee's rotary SEA;
* :mod:`~controller.system.filters` — causal filters of the measured signals;
* :mod:`~controller.system.kernels` — one control period of the leg as one compiled call;
* :mod:`~controller.system.leg` — :class:`SimulatedLeg`, the world one tick at a time;
* :mod:`~controller.system.result` — :class:`SimulationResult`, every tick of a run.
"""
