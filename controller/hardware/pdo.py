"""PDO mapping: writing it to a drive over SDO, and packing the mapped values on the fast path.

The host configures each PDO with the standard CiA 301 sequence (disable the PDO through bit 31
of its COB-ID, set the transmission type, clear the mapping count, write the entries, set the
count, enable). Both ends then pack and unpack the 8-byte payloads with one precompiled
``struct`` per PDO, built from the mapping and the object dictionary's data types, so the
200 Hz path does no object-dictionary look-ups.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from canopen import objectdictionary as od_types
from canopen.objectdictionary import ObjectDictionary, ODArray, ODRecord, ODVariable

PDO_DISABLED = 1 << 31
TRANSMISSION_SYNC = 1  # TxPDO: sent after every SYNC; RxPDO: applied at the next SYNC
RPDO_COM, RPDO_MAP = 0x1400, 0x1600
TPDO_COM, TPDO_MAP = 0x1800, 0x1A00

_STRUCT_CODES: dict[int, str] = {
    od_types.BOOLEAN: "?",
    od_types.INTEGER8: "b",
    od_types.UNSIGNED8: "B",
    od_types.INTEGER16: "h",
    od_types.UNSIGNED16: "H",
    od_types.INTEGER32: "i",
    od_types.UNSIGNED32: "I",
}


@dataclass(frozen=True, slots=True)
class PdoEntry:
    """One mapped object: index, sub-index and length in bits."""

    index: int
    subindex: int
    bits: int

    @property
    def mapping_value(self) -> int:
        """The UNSIGNED32 written to the mapping record (0x1600/0x1A00 sub n)."""
        return self.index << 16 | self.subindex << 8 | self.bits

    @classmethod
    def from_mapping_value(cls, value: int) -> PdoEntry:
        return cls(value >> 16 & 0xFFFF, value >> 8 & 0xFF, value & 0xFF)


def od_variable(od: ObjectDictionary, index: int, subindex: int = 0) -> ODVariable:
    """The variable at ``index:subindex`` of an object dictionary.

    Raises:
        KeyError: the object is not in the dictionary.
    """
    obj = od[index]
    if isinstance(obj, ODRecord | ODArray):
        return obj[subindex]
    return obj


class PdoCodec:
    """Packs and unpacks the values of one PDO (little-endian, in mapping order)."""

    __slots__ = ("entries", "size", "struct")

    def __init__(self, entries: Sequence[PdoEntry], od: ObjectDictionary) -> None:
        codes = []
        for e in entries:
            var = od_variable(od, e.index, e.subindex)
            code = None if var.data_type is None else _STRUCT_CODES.get(var.data_type)
            if code is None or struct.calcsize(code) * 8 != e.bits:
                raise ValueError(
                    f"object 0x{e.index:04X}:{e.subindex} ({var.name}) cannot be mapped as "
                    f"{e.bits} bits"
                )
            codes.append(code)
        self.entries = tuple(entries)
        self.struct = struct.Struct("<" + "".join(codes))
        self.size = self.struct.size
        if self.size > 8:
            raise ValueError(f"PDO of {self.size} bytes: a CAN 2.0 frame holds at most 8")

    def pack(self, *values: int) -> bytes:
        return self.struct.pack(*values)

    def unpack(self, data: bytes | bytearray) -> tuple[int, ...]:
        return self.struct.unpack_from(data)


def configure_pdo(
    write: Callable[[int, int, int], None],
    com_index: int,
    map_index: int,
    cob_id: int,
    entries: Sequence[PdoEntry],
    transmission_type: int = TRANSMISSION_SYNC,
) -> None:
    """Map ``entries`` into one PDO over SDO, in the CiA 301 order.

    Args:
        write: ``write(index, subindex, value)``, an SDO download of an integer.
        com_index: 0x1400 + n (RxPDO) or 0x1800 + n (TxPDO).
        map_index: 0x1600 + n or 0x1A00 + n.
        cob_id: 11-bit identifier of the PDO.
        entries: the objects, in payload order (empty: the PDO is left disabled).
        transmission_type: 1 = synchronous, every SYNC.
    """
    write(com_index, 1, cob_id | PDO_DISABLED)
    if not entries:
        return
    write(com_index, 2, transmission_type)
    write(map_index, 0, 0)
    for k, entry in enumerate(entries, start=1):
        write(map_index, k, entry.mapping_value)
    write(map_index, 0, len(entries))
    write(com_index, 1, cob_id)


@dataclass(frozen=True, slots=True)
class PdoLayout:
    """A PDO as configured in a node's object dictionary (what a drive reads at NMT start)."""

    cob_id: int
    enabled: bool
    transmission_type: int
    entries: tuple[PdoEntry, ...]


def read_layout(read: Callable[[int, int], int], com_index: int, map_index: int) -> PdoLayout:
    """The configuration of one PDO, through ``read(index, subindex) -> int``."""
    cob = read(com_index, 1)
    count = read(map_index, 0)
    entries = tuple(PdoEntry.from_mapping_value(read(map_index, k)) for k in range(1, count + 1))
    return PdoLayout(cob & 0x7FF, not cob & PDO_DISABLED, read(com_index, 2), entries)
