"""
The EDS files: equal to the object layout, read by canopen, checked by the bridge at start.

A drive whose EDS lacks or changes an object the master needs makes the bridge refuse to start
with that object named: in the check itself (every required object removed in turn), in a
simulated drive built from such an EDS, and in the installed hardware_bridge executable.
"""

import itertools
from pathlib import Path
import re

import can
from can.interfaces.virtual import VirtualBus
import canopen
from canopen.objectdictionary import ODVariable
import pytest
from ros_support import NodeProcess, private_bus, wait_for
from snake_path_follower.hardware import eds_check, eds_files
from snake_path_follower.hardware import object_layout as ol
from snake_path_follower.hardware.bus_config import BusConfig
from snake_path_follower.hardware.drive_master import DriveMaster
from snake_path_follower.hardware.mock_robot import MockRobot
from snake_path_follower.hardware.setpoints import SetpointGenerator
from snake_path_follower.tools.node_processes import installed_config
import yaml

_channels = itertools.count()
ROOT = Path(__file__).resolve().parents[1]
SOURCE_EDS = ROOT / 'snake_path_follower' / 'hardware' / 'eds'


def _variables(od):
    for index in od:
        obj = od[index]
        if isinstance(obj, ODVariable):
            yield obj
        else:
            yield from (obj[sub] for sub in obj.subindices)


def _described(od):
    return {(v.index, v.subindex): (v.name, v.data_type, v.access_type, v.default,
                                    bool(v.pdo_mappable), v.min, v.max) for v in _variables(od)}


@pytest.mark.parametrize('path, dictionary', [(eds_files.DRIVE_EDS, ol.drive_dictionary),
                                              (eds_files.ENCODER_EDS, ol.encoder_dictionary)])
@pytest.mark.parametrize('node_id', [1, 19, 127])
def test_the_shipped_eds_equals_the_object_layout(path, dictionary, node_id):
    shipped = _described(canopen.import_od(str(path), node_id))
    assert shipped == _described(dictionary(node_id))


def test_the_shipped_eds_files_are_what_the_generator_writes(tmp_path):
    for written in eds_files.write(tmp_path):
        shipped = SOURCE_EDS / written.name
        assert shipped.read_bytes() == written.read_bytes(), (
            f'{shipped.name} differs from the object layout: run '
            'python -m snake_path_follower.hardware.eds_files')


def test_the_shipped_eds_is_installed_with_the_package():
    share = installed_config('mock.yaml').rsplit('/config/', 1)[0]
    for path in (eds_files.DRIVE_EDS, eds_files.ENCODER_EDS):
        installed = f'{share}/eds/{path.name}'
        assert open(installed, 'rb').read() == (SOURCE_EDS / path.name).read_bytes()


def test_the_shipped_eds_offers_everything_the_bridge_needs():
    config = BusConfig.from_dict({})
    assert eds_check.check_config(config) == (str(eds_files.DRIVE_EDS),
                                              str(eds_files.ENCODER_EDS))


def _without(text, index, subindex):
    """EDS text with one object (a record's sub-index, or a whole variable) taken out."""
    section = f'{index:04X}sub{subindex:X}' if f'[{index:04X}sub' in text else f'{index:04X}'
    return re.sub(rf'\[{section}\][^\[]*', '', text)


def _changed(text, index, subindex, key, value):
    section = f'{index:04X}sub{subindex:X}' if f'[{index:04X}sub' in text else f'{index:04X}'
    return re.sub(rf'(\[{section}\][^\[]*?{key}=)[^\r\n]*', rf'\g<1>{value}', text)


@pytest.mark.parametrize('path, requirements', [
    (eds_files.DRIVE_EDS, ol.DRIVE_REQUIREMENTS),
    (eds_files.ENCODER_EDS, ol.ENCODER_REQUIREMENTS)])
def test_every_required_object_taken_out_is_named(tmp_path, path, requirements):
    text = path.read_text()
    for index, subindex, _, _, _, purpose in requirements:
        broken = tmp_path / 'broken.eds'
        broken.write_text(_without(text, index, subindex))
        with pytest.raises(eds_check.EdsMismatch) as error:
            eds_check.check_file(broken, requirements, 'drive_eds')
        assert f'0x{index:04X}:{subindex:02X} missing (needed for: {purpose})' in str(error.value)


def test_a_different_type_access_or_mapping_is_named(tmp_path):
    text = eds_files.DRIVE_EDS.read_text()
    text = _changed(text, ol.TARGET_POSITION, 0, 'DataType', '0x0007')
    text = _changed(text, ol.CONTROLWORD, 0, 'AccessType', 'ro')
    text = _changed(text, ol.POSITION_ACTUAL_VALUE, 0, 'PDOMapping', '0')
    broken = tmp_path / 'broken.eds'
    broken.write_text(text)
    with pytest.raises(eds_check.EdsMismatch) as error:
        eds_check.check_file(broken, ol.DRIVE_REQUIREMENTS, 'drive_eds')
    message = str(error.value)
    assert "0x607A:00 'Target position' is UNSIGNED32, the bridge needs INTEGER32" in message
    assert "0x6040:00 'Controlword' has access ro, the bridge must write it" in message
    assert "0x6064:00 'Position actual value' cannot be mapped into a PDO" in message
    assert 'not an eds' in str(pytest.raises(eds_check.EdsMismatch, eds_check.load,
                                             tmp_path / 'not an eds').value)


@pytest.fixture
def drive_without_limits(tmp_path):
    path = tmp_path / 'drive_without_607D.eds'
    path.write_text(_without(_without(eds_files.DRIVE_EDS.read_text(),
                                      ol.SOFTWARE_POSITION_LIMIT, 1),
                             ol.SOFTWARE_POSITION_LIMIT, 2))
    return path


def test_a_simulated_drive_built_from_that_eds_lacks_the_object(drive_without_limits):
    channel = f'test_eds_{next(_channels)}'
    config = BusConfig.from_dict({'interface': 'virtual', 'channel': channel,
                                  'drive_eds': str(drive_without_limits), 'sdo_timeout': 0.5})
    with pytest.raises(eds_check.EdsMismatch, match='0x607D:01 missing'):
        eds_check.check_config(config)
    mock = MockRobot(config).start()
    bus = VirtualBus(channel=channel)
    master = DriveMaster(config, SetpointGenerator(config), bus=bus)
    try:
        master.start()  # without the check: the SDO configuration fails on the real object
        drives = [n for n in master.snapshot().nodes if n.kind == 'drive']
        assert drives and all(not n.configured and '0x06090011' in n.config_error
                              for n in drives), drives[0].config_error
    finally:
        master.stop()
        mock.stop()
        bus.shutdown()


def test_the_installed_bridge_refuses_to_start_and_names_the_object(drive_without_limits):
    """mock_robot simulates drives built from that EDS; the bridge, told so, never starts."""
    bus = private_bus()
    eds = {'drive_eds': str(drive_without_limits)}
    group = yaml.safe_load(open(installed_config('mock.yaml')))['/**']['ros__parameters']
    listener = can.Bus(interface='udp_multicast', channel=group['channel'],
                       port=bus['udp_port'], fd=False)
    try:
        files = [installed_config('robot.yaml'), installed_config('mock.yaml')]
        with NodeProcess('mock_robot', files, {**bus, **eds}) as robot:
            robot.wait_for_output('simulating 19 drives', 30.0)
            with NodeProcess('hardware_bridge', files, {**bus, **eds}) as bridge:
                wait_for(lambda: not bridge.alive(), 30.0, what='exit on the EDS check')
                assert bridge.process.returncode == 1
                output = bridge.output()
                assert 'invalid parameters: drive_eds' in output
                assert '0x607D:01 missing (needed for: cable_travel / feed_travel minimum)' \
                    in output
                assert '0x607D:02 missing' in output
            assert robot.alive()
        # the bridge never opened the bus: no NMT command, no SDO request, no SYNC, no RPDO
        frames = []
        while (message := listener.recv(timeout=0.2)) is not None:
            frames.append(message.arbitration_id)
        assert not [c for c in frames if c == ol.NMT_COB_ID or c == ol.SYNC_COB_ID
                    or ol.SDO_RX_BASE < c < ol.SDO_RX_BASE + 0x80
                    or ol.RPDO1_BASE < c < ol.RPDO1_BASE + 0x80], frames
        assert frames, 'the listener heard nothing: the simulated robot was not on this bus'
    finally:
        listener.shutdown()


def test_the_doc_holds_the_required_objects_of_the_shipped_eds():
    doc = (ROOT / 'doc' / 'hardware_bridge.md').read_text()
    assert eds_check.tables() in doc, (
        'doc/hardware_bridge.md: paste the output of '
        'python -m snake_path_follower.hardware.eds_check --table')
