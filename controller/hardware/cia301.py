"""The CiA 301 words both ends of the bus use: NMT commands and states, COB-ID bases, codes.

The host (:mod:`~controller.hardware.drive`, :mod:`~controller.hardware.can_plant`) and the
drive emulator (:mod:`~controller.hardware.emulator`) take them from here, so a frame one
side sends is the frame the other side waits for. Values from CiA 301 (the CANopen
application layer); the power state machine of the drive profile is in
:mod:`~controller.hardware.cia402`.
"""

from __future__ import annotations

NMT_START = 0x01
"""NMT command *start remote node*: to OPERATIONAL."""
NMT_STOP = 0x02
"""NMT command *stop remote node*: to STOPPED."""
NMT_PRE_OPERATIONAL = 0x80
"""NMT command *enter pre-operational*."""
NMT_RESET_NODE = 0x81
"""NMT command *reset node*: the node answers with its boot-up message."""
NMT_RESET_COMMUNICATION = 0x82
"""NMT command *reset communication*."""

NMT_STATE_OPERATIONAL = 5
"""The NMT state a heartbeat reports while the node is OPERATIONAL."""
NMT_STATE_NAMES: dict[int, str] = {
    0: "BOOT-UP",
    4: "STOPPED",
    NMT_STATE_OPERATIONAL: "OPERATIONAL",
    127: "PRE-OPERATIONAL",
}
"""Heartbeat state byte -> the state's name."""

SYNC_COB_ID = 0x080
"""The SYNC message's identifier (no data)."""

EMCY_HEARTBEAT = 0x8130
"""EMCY error code: life guard / heartbeat error."""
ABORT_VALUE_RANGE = 0x06090030
"""SDO abort code: value range of parameter exceeded."""
