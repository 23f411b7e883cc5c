"""The CiA 402 power state machine, as both ends of the bus see it.

The host decodes the drive's statusword (0x6041) and picks the controlword (0x6040) that moves
it one transition closer to *operation enabled*; the drive emulator applies a controlword to
its own state. Both sides use the same table, so the emulator cannot drift from what the host
expects. Values from the CiA 402 profile (maxon *EPOS4 Firmware Specification*, §2.2):

=========================  =============  ================  ================================
state                      statusword     mask              controlword that leaves it
=========================  =============  ================  ================================
not ready to switch on     xxxx xxxx x0xx 0000  (0x4F, 0x00)  (automatic)
switch on disabled         0x40           (0x4F, 0x40)      shutdown 0x06
ready to switch on         0x21           (0x6F, 0x21)      switch on 0x07
switched on                0x23           (0x6F, 0x23)      enable operation 0x0F
operation enabled          0x27           (0x6F, 0x27)      (target)
quick stop active          0x07           (0x6F, 0x07)      disable voltage 0x00
fault reaction active      0x0F           (0x4F, 0x0F)      (automatic)
fault                      0x08           (0x4F, 0x08)      fault reset 0x80 (rising edge)
=========================  =============  ================  ================================
"""

from __future__ import annotations

from enum import StrEnum


class State402(StrEnum):
    """CiA 402 power states, named as the ``canopen`` library names them."""

    NOT_READY = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"


CIA402_DEVICE_PROFILE = 402
"""The low word of a CiA 402 drive's device type (0x1000)."""

CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080

_STATUS_MASKS: tuple[tuple[State402, int, int], ...] = (
    (State402.NOT_READY, 0x4F, 0x00),
    (State402.SWITCH_ON_DISABLED, 0x4F, 0x40),
    (State402.READY_TO_SWITCH_ON, 0x6F, 0x21),
    (State402.SWITCHED_ON, 0x6F, 0x23),
    (State402.OPERATION_ENABLED, 0x6F, 0x27),
    (State402.QUICK_STOP_ACTIVE, 0x6F, 0x07),
    (State402.FAULT_REACTION_ACTIVE, 0x4F, 0x0F),
    (State402.FAULT, 0x4F, 0x08),
)

SW_VOLTAGE_ENABLED = 0x0010
SW_WARNING = 0x0080
SW_REMOTE = 0x0200

# The statusword a drive shows in each state (bit 4 "voltage enabled" and bit 9 "remote"
# set where an EPOS4 on a powered bus sets them).
STATUSWORD: dict[State402, int] = {
    State402.NOT_READY: 0x0000,
    State402.SWITCH_ON_DISABLED: 0x0040 | SW_REMOTE,
    State402.READY_TO_SWITCH_ON: 0x0021 | SW_VOLTAGE_ENABLED | SW_REMOTE,
    State402.SWITCHED_ON: 0x0023 | SW_VOLTAGE_ENABLED | SW_REMOTE,
    State402.OPERATION_ENABLED: 0x0027 | SW_VOLTAGE_ENABLED | SW_REMOTE,
    State402.QUICK_STOP_ACTIVE: 0x0007 | SW_VOLTAGE_ENABLED | SW_REMOTE,
    State402.FAULT_REACTION_ACTIVE: 0x000F | SW_REMOTE,
    State402.FAULT: 0x0008 | SW_REMOTE,
}


def decode_statusword(statusword: int) -> State402:
    """The power state a statusword reports.

    Raises:
        ValueError: a statusword that matches no state (not a CiA 402 drive).
    """
    for state, mask, value in _STATUS_MASKS:
        if statusword & mask == value:
            return state
    raise ValueError(f"statusword 0x{statusword:04X} matches no CiA 402 state")


def controlword_towards_enabled(state: State402) -> int | None:
    """The controlword that moves a drive one transition towards *operation enabled*.

    ``None`` where the drive moves by itself (not ready, fault reaction) or is already there.
    From fault the host must produce a rising edge of bit 7: send 0x00, then this 0x80.
    From quick stop the path goes through *switch on disabled* (transition 12).
    """
    return {
        State402.SWITCH_ON_DISABLED: CW_SHUTDOWN,
        State402.READY_TO_SWITCH_ON: CW_SWITCH_ON,
        State402.SWITCHED_ON: CW_ENABLE_OPERATION,
        State402.QUICK_STOP_ACTIVE: CW_DISABLE_VOLTAGE,
        State402.FAULT: CW_FAULT_RESET,
    }.get(state)


def _is_shutdown(cw: int) -> bool:
    return cw & 0x87 == 0x06


def _is_switch_on(cw: int) -> bool:
    return cw & 0x8F == 0x07


def _is_enable(cw: int) -> bool:
    return cw & 0x8F == 0x0F


def _is_disable_voltage(cw: int) -> bool:
    return cw & 0x82 == 0x00


def _is_quick_stop(cw: int) -> bool:
    return cw & 0x86 == 0x02


def apply_controlword(state: State402, controlword: int, previous: int) -> State402:
    """The drive side: the state after receiving ``controlword`` (``previous`` was the last one).

    Transition numbers are those of CiA 402 Figure 4. Fault reset acts on a rising edge of
    bit 7 only; the caller decides whether the fault's cause is gone.
    """
    cw = controlword & 0xFFFF
    if state is State402.FAULT:
        rising = bool(cw & CW_FAULT_RESET) and not previous & CW_FAULT_RESET
        return State402.SWITCH_ON_DISABLED if rising else state  # 15
    if state in (State402.NOT_READY, State402.FAULT_REACTION_ACTIVE):
        return state
    if state is State402.SWITCH_ON_DISABLED:
        return State402.READY_TO_SWITCH_ON if _is_shutdown(cw) else state  # 2
    if _is_disable_voltage(cw):
        return State402.SWITCH_ON_DISABLED  # 7, 9, 10, 12
    if state is State402.QUICK_STOP_ACTIVE:
        return State402.OPERATION_ENABLED if _is_enable(cw) else state  # 16
    if _is_quick_stop(cw):
        if state is State402.OPERATION_ENABLED:
            return State402.QUICK_STOP_ACTIVE  # 11
        return State402.SWITCH_ON_DISABLED  # 7, 10
    if _is_shutdown(cw):
        return State402.READY_TO_SWITCH_ON  # 6, 8
    if state is State402.READY_TO_SWITCH_ON:
        return State402.SWITCHED_ON if _is_switch_on(cw) or _is_enable(cw) else state  # 3
    if state is State402.SWITCHED_ON:
        return State402.OPERATION_ENABLED if _is_enable(cw) else state  # 4
    # operation enabled
    return State402.SWITCHED_ON if _is_switch_on(cw) else state  # 5
