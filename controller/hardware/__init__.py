"""The CAN hardware path: CANopen/CiA 402 drives over python-can, encoders, a drive emulator.

Modules, one job each:

* :mod:`~controller.hardware.settings` — bus, node ids, liveness, transmissions;
* :mod:`~controller.hardware.cia301` — CiA 301 NMT commands and states, COB-IDs, codes
  (both ends);
* :mod:`~controller.hardware.cia402` — the CiA 402 power state machine (both ends);
* :mod:`~controller.hardware.profiles` — EPOS4 (cyclic synchronous torque) and EPOS2
  (current mode) objects and units; ``eds/`` holds our minimal EDS of each;
* :mod:`~controller.hardware.pdo` — PDO mapping over SDO and the payload codecs;
* :mod:`~controller.hardware.network` — the injected or opened bus and its canopen network;
* :mod:`~controller.hardware.drive` — the host side of one drive (bring-up, cyclic torque,
  heartbeat and EMCY supervision, stop);
* :mod:`~controller.hardware.encoders` — the passive joints' encoder interface;
* :mod:`~controller.hardware.can_plant` — :class:`CanPlant`, the plant the loop drives;
* :mod:`~controller.hardware.emulator` — emulated EPOS4/EPOS2 drives on a simulated leg,
  with fault injection, and :class:`EmulatedCanPlant`;
* :mod:`~controller.hardware.busload` — CAN bus load per tick.

Nothing here is imported by ``controller`` at start-up: :func:`controller.runtime.plant.make_plant`
loads it on first use.
"""
