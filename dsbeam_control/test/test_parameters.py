"""The nodes' parameter tables: descriptors, choices, and agreement with config/*.yaml."""

import pathlib

import pytest
import yaml
from dsbeam_control.can.settings import CAN_PARAMETERS
from dsbeam_control.controller.node import GEOMETRY_PARAMETERS, controller_parameters
from dsbeam_control.kinematics import ArmGeometry
from dsbeam_control.node_tools import DRIVE_GUARDS
from dsbeam_control.parameters import Param, table_defaults
from dsbeam_sim_node.sim_node import SIM_PARAMETERS

REPO = pathlib.Path(__file__).resolve().parents[2]
TABLES = {
    'controller': (REPO / 'dsbeam_control/config/controller.yaml',
                   GEOMETRY_PARAMETERS + controller_parameters(ArmGeometry.default())),
    'sim_node': (REPO / 'dsbeam_sim_node/config/sim_node.yaml', SIM_PARAMETERS + DRIVE_GUARDS),
    'can_driver': (REPO / 'dsbeam_control/config/can_driver.yaml',
                   CAN_PARAMETERS + DRIVE_GUARDS),
}


@pytest.mark.parametrize('node', sorted(TABLES))
def test_config_files_give_every_parameter_its_code_default(node):
    path, table = TABLES[node]
    document = yaml.safe_load(path.read_text())
    values = document['/**/%s' % node]['ros__parameters']
    assert values == table_defaults(table)


@pytest.mark.parametrize('node', sorted(TABLES))
def test_every_row_is_described_and_its_default_is_allowed(node):
    _, table = TABLES[node]
    assert len({row.name for row in table}) == len(table)
    for row in table:
        assert row.description and row.problem(row.default) is None
        if row.low is not None:
            assert row.low <= row.default <= row.high, row.name


def test_descriptors_carry_the_range_and_the_choices():
    number = Param('rate', 250.0, 'control rate [Hz]', 50.0, 1000.0).descriptor()
    assert number.read_only and number.floating_point_range[0].to_value == 1000.0
    count = Param('max_waypoints', 1000, 'most waypoints', 1, 100000, read_only=False)
    assert count.descriptor().integer_range[0].from_value == 1 and not count.read_only
    choice = Param('interpolation', 'task', 'strategy', choices=('task', 'rack'))
    assert 'one of: task, rack' in choice.descriptor().description
    assert choice.problem('rack') is None
    assert choice.problem('spline') == "interpolation must be one of task, rack, got 'spline'"
