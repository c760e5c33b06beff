"""
Does a device's EDS offer what the master needs? Checked at start, before anything moves.

The bridge parameters `drive_eds` and `encoder_eds` name the EDS files of the robot's drives
and encoder modules ('' = the simulated devices' files shipped in hardware/eds/). Every object
the master writes or reads (object_layout.DRIVE_REQUIREMENTS / ENCODER_REQUIREMENTS: SDO
configuration, PDO mapping and the mapped objects) must exist there with the same data type,
the access the master needs and, where it goes into a PDO, PDO mapping allowed; the mapped
objects must fit into one PDO (8 bytes). `check_config` raises EdsMismatch naming every missing
or different object, so the bridge refuses to start.

    python -m snake_path_follower.hardware.eds_check [--table] [drive.eds [encoder.eds]]
checks the files (default: the shipped ones) and prints what it found, or with --table the
markdown table of the objects the bridge requires (doc/hardware_bridge.md holds its output).
"""

from pathlib import Path
import sys
from typing import Any, List, Optional, Sequence, Tuple, Union

import canopen
from canopen.objectdictionary import ODVariable

from snake_path_follower.hardware import eds_files
from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.bus_config import ConfigError

TYPE_NAMES = {1: 'BOOLEAN', 2: 'INTEGER8', 3: 'INTEGER16', 4: 'INTEGER32', 5: 'UNSIGNED8',
              6: 'UNSIGNED16', 7: 'UNSIGNED32', 8: 'REAL32', 9: 'VISIBLE_STRING',
              0x0A: 'OCTET_STRING', 0x0F: 'DOMAIN', 0x11: 'REAL64', 0x15: 'INTEGER64',
              0x1B: 'UNSIGNED64'}
_ACCESS_WORDS = {'r': 'read', 'w': 'write', 'rw': 'read and write'}


class EdsMismatch(ConfigError):
    """An EDS that cannot be read or lacks objects the master needs (names them)."""


def type_name(data_type: int) -> str:
    return TYPE_NAMES.get(data_type, f'type 0x{data_type:04X}')


def load(path: Union[str, Path], node_id: int = 1) -> canopen.ObjectDictionary:
    """Read an EDS with canopen.import_od; EdsMismatch if it cannot be read."""
    try:
        return canopen.import_od(str(path), node_id)
    except Exception as error:  # noqa: B902 - configparser, KeyError, ValueError, OSError...
        raise EdsMismatch(f'cannot read EDS {path}: {error}') from None


def _variable(od, index, subindex):
    if index not in od:
        return None
    obj = od[index]
    if isinstance(obj, ODVariable):
        return obj if subindex == 0 else None
    # only sub-indices the EDS describes (canopen makes up any other ARRAY entry from entry 1)
    return obj.subindices.get(subindex)


def problems(od: canopen.ObjectDictionary, requirements: Sequence[tuple]) -> List[str]:
    """Return one line per required object that is missing or different in `od`."""
    found = []
    pdo_bits = {'rpdo': 0, 'tpdo': 0}
    for index, subindex, data_type, access, pdo, purpose in requirements:
        name = f'0x{index:04X}:{subindex:02X}'
        variable = _variable(od, index, subindex)
        if variable is None:
            found.append(f'{name} missing (needed for: {purpose})')
            continue
        if variable.data_type != data_type:
            found.append(f'{name} {variable.name!r} is {type_name(variable.data_type)}, '
                         f'the bridge needs {type_name(data_type)}')
        if ('w' in access and not variable.writable) or (
                'r' in access and not variable.readable):
            found.append(f'{name} {variable.name!r} has access {variable.access_type}, '
                         f'the bridge must {_ACCESS_WORDS[access]} it')
        if pdo and not variable.pdo_mappable:
            found.append(f'{name} {variable.name!r} cannot be mapped into a PDO '
                         f'(the bridge maps it into its {pdo.upper()})')
        if pdo:
            pdo_bits[pdo] += len(variable) if variable.data_type in TYPE_NAMES else 0
    for pdo, bits in pdo_bits.items():
        if bits > 64:
            found.append(f'the {pdo.upper()} objects need {bits} bits, a PDO holds 64')
    return found


def check_file(path: Union[str, Path], requirements: Sequence[tuple], what: str) -> None:
    """Raise EdsMismatch naming every problem of the EDS at `path`."""
    found = problems(load(path), requirements)
    if found:
        raise EdsMismatch(f'{what} {path} lacks what the bridge needs: ' + '; '.join(found))


def eds_paths(config: Any) -> Tuple[Any, Any]:
    """EDS files of (drives, encoder modules) the configuration names, or the shipped ones."""
    values = getattr(config, 'values', None) or {}
    return (values.get('drive_eds') or str(eds_files.DRIVE_EDS),
            values.get('encoder_eds') or str(eds_files.ENCODER_EDS))


def check_config(config: Any) -> Tuple[Any, Any]:
    """Check the drives' and encoder modules' EDS of `config`; return the paths checked."""
    drive_eds, encoder_eds = eds_paths(config)
    errors = []
    for path, requirements, what in ((drive_eds, ol.DRIVE_REQUIREMENTS, 'drive_eds'),
                                     (encoder_eds, ol.ENCODER_REQUIREMENTS, 'encoder_eds')):
        try:
            check_file(path, requirements, what)
        except EdsMismatch as error:
            errors.append(str(error))
    if errors:
        raise EdsMismatch(' | '.join(errors))
    return drive_eds, encoder_eds


def table(path: Union[str, Path], requirements: Sequence[tuple]) -> str:
    """Markdown table of the required objects as the EDS at `path` describes them."""
    od = load(path)
    rows = ['| object | name in the EDS | type | access | PDO | the bridge uses it for |',
            '|---|---|---|---|---|---|']
    for index, subindex, _, access, pdo, purpose in requirements:
        variable = _variable(od, index, subindex)
        name = variable.name if variable is not None else '(missing)'
        kind = type_name(variable.data_type) if variable is not None else ''
        rows.append(f'| 0x{index:04X}:{subindex:02X} | {name} | {kind} | '
                    f'{_ACCESS_WORDS[access]} | {pdo.upper() if pdo else ""} | {purpose} |')
    return '\n'.join(rows)


def tables(drive_eds: Any = eds_files.DRIVE_EDS, encoder_eds: Any = eds_files.ENCODER_EDS) -> str:
    """Both tables with their headings, as doc/hardware_bridge.md holds them."""
    return (f'Drives ({drive_eds.name if hasattr(drive_eds, "name") else drive_eds}):\n\n'
            + table(drive_eds, ol.DRIVE_REQUIREMENTS)
            + f'\n\nEncoder modules '
            f'({encoder_eds.name if hasattr(encoder_eds, "name") else encoder_eds}):\n\n'
            + table(encoder_eds, ol.ENCODER_REQUIREMENTS) + '\n')


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    show_table = '--table' in args
    files = [a for a in args if a != '--table']
    drive_eds = files[0] if files else eds_files.DRIVE_EDS
    encoder_eds = files[1] if len(files) > 1 else eds_files.ENCODER_EDS
    if show_table:
        print(tables(drive_eds, encoder_eds), end='')
        return 0
    status = 0
    for path, requirements, what in ((drive_eds, ol.DRIVE_REQUIREMENTS, 'drive'),
                                     (encoder_eds, ol.ENCODER_REQUIREMENTS, 'encoder module')):
        try:
            check_file(path, requirements, what)
            print(f'{what} {path}: offers every object the bridge needs')
        except EdsMismatch as error:
            print(error)
            status = 1
    return status


if __name__ == '__main__':
    raise SystemExit(main())
